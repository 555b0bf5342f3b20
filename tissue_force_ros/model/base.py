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

User effects (``effects.register_effect``): :meth:`Model.simulate` adds their terms to the
measured force after the kernel (:func:`.effects.user_force` over the whole trajectory);
:class:`Stepper` calls the same :func:`.effects.user_force` at each step on the latest
``stream_window`` samples (:class:`UserTermStream`) and adds its last value, so streaming
equals batch for a causal term that looks back no further; it refuses a model that enables a
user effect registered without a window (ValueError).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from . import kernels as k
from . import phases as ph
from .effects import backward_rate, Effects, user_effect, user_force


@dataclass
class Simulation:
    """
    Result of a batch run; arrays share the length of ``t``.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times, s (the input).
    x : numpy.ndarray
        Depths, m (the input).
    v : numpy.ndarray
        Speeds, m/s (the input).
    force : numpy.ndarray
        Measured axial force, N (tissue force through the sensor effects, plus the terms of
        any user effects).
    tissue_force : numpy.ndarray
        Axial force of the tissue on the tool before the sensor effects, N.
    phase : numpy.ndarray
        Int codes of ``phases.py``.
    events : numpy.ndarray
        Int bit masks of ``phases.EV_*``.

    """

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    force: np.ndarray
    tissue_force: np.ndarray
    phase: np.ndarray
    events: np.ndarray

    def event_indices(self, code: int) -> np.ndarray:
        """
        Return the sample indices where event ``code`` happened.

        Parameters
        ----------
        code : int
            Event bit number, one of ``phases.EV_*``.

        Returns
        -------
        numpy.ndarray
            Indices (int64) of the samples whose event mask has bit ``code`` set.

        """
        return np.flatnonzero(self.events.astype(np.int64) >> code & 1)


class UserTermStream:
    """
    The enabled user effects' terms, streamed: one call of :func:`.effects.user_force` per step.

    Holds the latest ``window`` samples (the largest ``stream_window`` of the enabled user
    effects, at least 2 so that ``ctx.a`` at the last sample is the batch's backward
    difference) of what a term's :class:`.effects.TermContext` carries, and evaluates the terms
    on them exactly as the batch :meth:`Model.simulate` does on a whole trajectory; the value
    at the last sample is the step's. Before ``window`` samples the window is the samples so
    far, as the batch sees the start of a recording.

    Parameters
    ----------
    effects : Effects
        The model's :class:`.effects.Effects`.

    Raises
    ------
    ValueError
        If an enabled user effect was registered without a ``stream_window``.

    """

    #: rows of the window: t s, x m, v m/s, force N, tissue force N, phase code, event mask
    ROWS = 7

    def __init__(self, effects: Effects) -> None:
        names = effects.user_names()
        users = [user_effect(n) for n in names]
        lacking = [u.name for u in users if u.stream_window < 1]
        if lacking:
            raise ValueError(
                f'user effect(s) {", ".join(lacking)} cannot stream: registered without a '
                'stream_window, its Python term is applied by the batch simulate() only; '
                'register it with register_effect(..., stream_window=N), N the samples its '
                'term looks at (1: the current one only), to stream it')
        self.effects = effects
        self.names = tuple(names)
        self.window = max([2] + [u.stream_window for u in users])
        self.buf = np.zeros((self.ROWS, self.window))
        self.n = 0

    def step(self, t: float, x: float, v: float, force: float, tissue_force: float,
             phase: int, events: int) -> float:
        """
        Append one sample (SI) and return the user terms' summed force at it, N.

        Parameters
        ----------
        t : float
            Time, s since the start of the recording.
        x : float
            Measured depth, m.
        v : float
            Measured speed, m/s.
        force : float
            Measured model force before any user term, N.
        tissue_force : float
            Tissue force before the sensor effects, N.
        phase : int
            Phase code of ``phases.py``.
        events : int
            Event bit mask of ``phases.EV_*``.

        Returns
        -------
        float
            The enabled user terms' summed force at this sample, N.

        """
        b = self.buf
        b[:, :-1] = b[:, 1:]
        b[0, -1] = t
        b[1, -1] = x
        b[2, -1] = v
        b[3, -1] = force
        b[4, -1] = tissue_force
        b[5, -1] = phase
        b[6, -1] = events
        n = self.n + 1 if self.n < self.window else self.window
        self.n = n
        s = self.window - n
        total = user_force(self.effects, b[0, s:], b[1, s:], b[2, s:], b[3, s:], b[4, s:],
                           b[5, s:], b[6, s:])
        return float(total[-1])

    def reset(self) -> None:
        """Forget the samples (an intact site, a new time line)."""
        self.n = 0

    def snapshot(self) -> tuple[np.ndarray, int]:
        """
        Return a copy of the window.

        Returns
        -------
        tuple of (numpy.ndarray, int)
            The window's buffer (copied) and the number of samples held.

        """
        return self.buf.copy(), self.n

    def restore(self, snap: tuple[np.ndarray, int]) -> None:
        """
        Restore a window returned by :meth:`snapshot`.

        Parameters
        ----------
        snap : tuple of (numpy.ndarray, int)
            A value returned by :meth:`snapshot`.

        """
        self.buf, self.n = snap[0].copy(), snap[1]


class Stepper:
    """
    Streaming evaluation of one insertion site: call :meth:`step` once per tick.

    ``step(x, v, dt)`` returns ``(force, phase, events)``: the axial force in N (measured, i.e.
    with any sensor effects, plus the terms of streamable user effects), the phase code and the
    event bit mask of this step. Time advances by ``dt`` from 0 unless ``t`` (s since the start
    of the recording) is given.

    Every equation is the batch's: the nine built-in effects act inside the compiled kernel
    (``kernels.tp_step`` / ``layered_kernels.ly_step``, the functions the batch loops call),
    user effects through :class:`UserTermStream` (the batch's :func:`.effects.user_force` on
    the latest samples).

    Parameters
    ----------
    model : Model
        The model to stream (its parameters, effects and step kernel).

    Raises
    ------
    ValueError
        If the model enables a user effect registered without a ``stream_window``
        (``effects.register_effect``): its Python term may need the whole trajectory, so only
        :meth:`Model.simulate` runs it.

    """

    def __init__(self, model: Model) -> None:
        self._user = UserTermStream(model.effects) if model.effects.user_names() else None
        self._kernel = model._step_kernel
        self._p = model.kernel_params()
        self._on, self._ep = model.effects.arrays()
        self.state, self.hist = k.new_state()
        self.t = 0.0

    def step(self, x: float, v: float, dt: float,
             t: float | None = None) -> tuple[float, int, int]:
        """
        Advance by one sample at depth ``x`` (m) and speed ``v`` (m/s) after ``dt`` (s).

        Parameters
        ----------
        x : float
            Measured depth, m.
        v : float
            Measured speed, m/s.
        dt : float
            Time since the previous sample, s.
        t : float, optional
            Time, s since the start of the recording; default: the previous ``t`` plus
            ``dt`` (0 at the first step).

        Returns
        -------
        force : float
            Axial force, N (measured: with any sensor effects, plus the terms of streamable
            user effects).
        phase : int
            Phase code of this step.
        events : int
            Event bit mask of this step.

        """
        if t is None:
            t = self.t + dt if self.state[k.S_INIT] else 0.0
        self.t = t
        f = self._kernel(self.state, self.hist, self._p, self._on, self._ep,
                         float(t), float(x), float(v), float(dt))
        st = self.state
        if self._user is not None:
            f += self._user.step(t, x, v, f, st[k.S_FT], st[k.S_PHASE], st[k.S_EVENTS])
        return f, int(st[k.S_PHASE]), int(st[k.S_EVENTS])

    def reset(self) -> None:
        """Return the site to intact and forget the history (the ``~/reset`` service)."""
        self.state, self.hist = k.new_state()
        self.t = 0.0
        if self._user is not None:
            self._user.reset()

    @property
    def phase(self) -> int:
        """Current phase code."""
        return int(self.state[k.S_PHASE])

    @property
    def phase_name(self) -> str:
        """Current phase name."""
        return ph.PHASE_NAMES[self.phase]

    @property
    def tissue_force(self) -> float:
        """Tissue force of the last step before sensor effects, N."""
        return float(self.state[k.S_FT])

    @property
    def fractured(self) -> bool:
        """True once the three-phase site has fractured or the layered one been entered."""
        return bool(self.state[k.S_FRACT])

    def snapshot(self) -> tuple:
        """
        Return a copy of the internal state (for the node's passivity/fault handling).

        Returns
        -------
        tuple
            ``(state, hist, t, user)``: copies of the kernel state and history arrays, the
            time (s) and the user terms' window (:meth:`UserTermStream.snapshot`, or None).

        """
        user = self._user.snapshot() if self._user is not None else None
        return self.state.copy(), self.hist.copy(), self.t, user

    def restore(self, snap: tuple) -> None:
        """
        Restore a state returned by :meth:`snapshot` (of a stepper of the same effects).

        Parameters
        ----------
        snap : tuple
            A value returned by :meth:`snapshot`; a user terms' window that is missing or of
            another shape resets the user terms instead.

        """
        self.state, self.hist, self.t = snap[0].copy(), snap[1].copy(), snap[2]
        if self._user is not None:
            if len(snap) > 3 and snap[3] is not None \
                    and snap[3][0].shape == self._user.buf.shape:
                self._user.restore(snap[3])
            else:
                self._user.reset()


class Model:
    """
    Base of the tissue models: parameters, an effect set, a stepper and a batch simulator.

    Subclasses set ``name``, ``params_class``, ``_step_kernel``, ``_batch_kernel`` and
    ``kernel_params()``.

    Parameters
    ----------
    params : object
        The model's parameters (SI), an instance of the subclass' ``params_class``
        (``ThreePhaseParams``, ``LayeredParams``; the base knows no model).
    effects : Effects or mapping, optional
        The enabled effects: an :class:`.effects.Effects`, or a mapping ``{name: {param:
        value}}`` it is built from; default: none.
    check : bool, default True
        Validate the parameters and effects (``params.validate()``, ``Effects.validate``).

    Raises
    ------
    ValueError
        If ``check`` and a parameter or effect value breaks a rule ("unphysical parameters").

    """

    name = 'model'
    params_class = None

    def __init__(self, params: Any,
                 effects: Effects | Mapping[str, Mapping[str, float]] | None = None,
                 check: bool = True) -> None:
        self.params = params
        self.effects = effects if isinstance(effects, Effects) else Effects(effects)
        if check:
            problems = list(params.validate()) + self.effects.validate(
                getattr(params, 'tau_s', None))
            if problems:
                raise ValueError('unphysical parameters: ' + '; '.join(problems))

    def stepper(self) -> Stepper:
        """
        Return a new streaming :class:`Stepper` for an intact site.

        Returns
        -------
        Stepper
            A stepper of this model's parameters and effects.

        Raises
        ------
        ValueError
            If the model enables a user effect registered without a ``stream_window``.

        """
        return Stepper(self)

    def simulate(self, t: ArrayLike, x: ArrayLike, v: ArrayLike | None = None,
                 dt0: float = 0.0) -> Simulation:
        """
        Run the model over a whole trajectory and return a :class:`Simulation`.

        Parameters
        ----------
        t : array_like
            Sample times, s since the start of the recording (non-decreasing).
        x : array_like
            Depths, m.
        v : array_like, optional
            Speeds, m/s (default: backward differences of ``x``, 0 at the first sample).
        dt0 : float, default 0.0
            Time step assumed before the first sample, s.

        Returns
        -------
        Simulation
            The batch result, with the enabled user effects' terms added to ``force``.

        Raises
        ------
        ValueError
            If ``t``, ``x`` and ``v`` are not 1-D of one length.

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


def derive_velocity(t: ArrayLike, x: ArrayLike) -> np.ndarray:
    """
    Backward-difference speed of ``x(t)``, m/s; 0 at the first sample and where dt = 0.

    Parameters
    ----------
    t : array_like
        Sample times, s.
    x : array_like
        Depths, m.

    Returns
    -------
    numpy.ndarray
        Speeds, m/s.

    """
    return backward_rate(t, x)
