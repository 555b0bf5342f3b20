# Copyright 2026 tissue_force_ros maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
What every model shares: a streaming :class:`Stepper` and a batch :meth:`Model.simulate`.

Both drive the model's one step kernel (``kernels.py``): the stepper calls it once per tick
from Python, the batch runs it in a compiled loop. ``Simulation`` holds a batch result.

User effects (``effects.register_effect``) are batch only: :meth:`Model.simulate` adds their
terms to the measured force after the kernel; :class:`Stepper` refuses a model that enables
one (ValueError), so streaming and batch never disagree.
"""

from dataclasses import dataclass

import numpy as np

from . import kernels as k
from . import phases as ph
from .effects import backward_rate, Effects, user_force


@dataclass
class Simulation:
    """
    Result of a batch run; arrays share the length of ``t``.

    Attributes
    ----------
    t : s, x : m, v : m/s (the inputs)
    force : N, measured axial force (tissue force through the sensor effects, plus the
        terms of any user effects)
    tissue_force : N, axial force of the tissue on the tool before the sensor effects
    phase : int codes of ``phases.py``
    events : int bit masks of ``phases.EV_*``

    """

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    force: np.ndarray
    tissue_force: np.ndarray
    phase: np.ndarray
    events: np.ndarray

    def event_indices(self, code):
        """Return the sample indices where event ``code`` happened."""
        return np.flatnonzero(self.events.astype(np.int64) >> code & 1)


class Stepper:
    """
    Streaming evaluation of one insertion site: call :meth:`step` once per tick.

    ``step(x, v, dt)`` returns ``(force, phase, events)``: the axial force in N (measured, i.e.
    with any sensor effects), the phase code and the event bit mask of this step. Time
    advances by ``dt`` from 0 unless ``t`` (s since the start of the recording) is given.

    :raises ValueError: if the model enables a user effect (``effects.register_effect``):
        its Python term acts on whole trajectories, which a 1 kHz stepper cannot run while
        keeping streaming equal to batch; use :meth:`Model.simulate` for such models
    """

    def __init__(self, model):
        user = model.effects.user_names()
        if user:
            raise ValueError(f'user effect(s) {", ".join(user)} cannot stream: a registered '
                             'Python term is applied by the batch simulate() only, the '
                             'streaming stepper (and the force node) runs the compiled '
                             'kernel with the nine built-in effects; remove it from the '
                             'effects to stream')
        self._kernel = model._step_kernel
        self._p = model.kernel_params()
        self._on, self._ep = model.effects.arrays()
        self.state, self.hist = k.new_state()
        self.t = 0.0

    def step(self, x, v, dt, t=None):
        """Advance by one sample at depth ``x`` (m) and speed ``v`` (m/s) after ``dt`` (s)."""
        if t is None:
            t = self.t + dt if self.state[k.S_INIT] else 0.0
        self.t = t
        f = self._kernel(self.state, self.hist, self._p, self._on, self._ep,
                         float(t), float(x), float(v), float(dt))
        st = self.state
        return f, int(st[k.S_PHASE]), int(st[k.S_EVENTS])

    def reset(self):
        """Return the site to intact and forget the history (the ``~/reset`` service)."""
        self.state, self.hist = k.new_state()
        self.t = 0.0

    @property
    def phase(self):
        """Current phase code."""
        return int(self.state[k.S_PHASE])

    @property
    def phase_name(self):
        """Current phase name."""
        return ph.PHASE_NAMES[self.phase]

    @property
    def tissue_force(self):
        """Tissue force of the last step before sensor effects, N."""
        return float(self.state[k.S_FT])

    @property
    def fractured(self):
        """True once the site has fractured (three-phase) or been entered (layered)."""
        return bool(self.state[k.S_FRACT])

    def snapshot(self):
        """Return a copy of the internal state (for the node's passivity/fault handling)."""
        return self.state.copy(), self.hist.copy(), self.t

    def restore(self, snap):
        """Restore a state returned by :meth:`snapshot`."""
        self.state, self.hist, self.t = snap[0].copy(), snap[1].copy(), snap[2]


class Model:
    """
    Base of the tissue models: parameters, an effect set, a stepper and a batch simulator.

    Subclasses set ``name``, ``params_class``, ``_step_kernel``, ``_batch_kernel`` and
    ``kernel_params()``.
    """

    name = 'model'
    params_class = None

    def __init__(self, params, effects=None, check=True):
        self.params = params
        self.effects = effects if isinstance(effects, Effects) else Effects(effects)
        if check:
            problems = list(params.validate()) + self.effects.validate(
                getattr(params, 'tau_s', None))
            if problems:
                raise ValueError('unphysical parameters: ' + '; '.join(problems))

    def stepper(self):
        """Return a new streaming :class:`Stepper` for an intact site."""
        return Stepper(self)

    def simulate(self, t, x, v=None, dt0=0.0):
        """
        Run the model over a whole trajectory and return a :class:`Simulation`.

        :param t: sample times, s since the start of the recording (non-decreasing)
        :param x: depths, m
        :param v: speeds, m/s (default: backward differences of ``x``, 0 at the first sample)
        :param dt0: time step assumed before the first sample, s
        """
        t = np.ascontiguousarray(t, dtype=float)
        x = np.ascontiguousarray(x, dtype=float)
        if v is None:
            v = derive_velocity(t, x)
        v = np.ascontiguousarray(v, dtype=float)
        if not (t.shape == x.shape == v.shape) or t.ndim != 1:
            raise ValueError(f't, x, v must be 1-D of one length, got {t.shape}, {x.shape}, '
                             f'{v.shape}')
        n = t.shape[0]
        f = np.empty(n)
        ft = np.empty(n)
        phase = np.empty(n)
        ev = np.empty(n)
        st, hist = k.new_state()
        on, ep = self.effects.arrays()
        self._batch_kernel(st, hist, self.kernel_params(), on, ep, t, x, v, float(dt0),
                           f, ft, phase, ev)
        return self._with_user_terms(Simulation(t, x, v, f, ft, phase.astype(np.int8),
                                                ev.astype(np.int16)))

    def _with_user_terms(self, sim):
        """Add the enabled user effects' terms to ``sim.force`` (after the kernel); return sim."""
        extra = user_force(self.effects, sim.t, sim.x, sim.v, sim.force, sim.tissue_force,
                           sim.phase, sim.events)
        if extra is not None:
            sim.force = sim.force + extra
        return sim


def derive_velocity(t, x):
    """Backward-difference speed of ``x(t)``, m/s; 0 at the first sample and where dt = 0."""
    return backward_rate(t, x)
