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
The live mismatch watcher: measured force against the model's own prediction at each stamp.

The node hands every tick's prediction (:meth:`MismatchWatcher.predict`) and every measured
sample (:meth:`MismatchWatcher.measured`). Each measured sample waits until predictions
bracket its stamp, is aligned with them by linear interpolation (force, depth, speed), labelled
with its region (:data:`REGIONS`, from the model's phase; ``rupture`` is the window of
``rupture_window`` s on either side of a fracture or puncture, so samples are committed that
much later) and added to its region's running sums (:class:`.stats.Sums`, O(1)).

Regions: ``free`` (phases FREE, EXITED: out of contact, where the noise is measured),
``deformation`` (DEFORMATION, PUNCTURING), ``rupture`` (the window around FRACTURE or
PUNCTURE), ``cutting`` (CUTTING, BEHIND_FRONT: after the rupture in the tissue, holds and the
retraction included). An *episode* is one free visit, or one region of one insertion (from its
CONTACT event or a site reset to its EXIT: a tip that enters the cut site again without a
reset starts another trial, whose specimen terms are its own). While cutting inwards, samples
whose model force is below :data:`FLOOR_GUARD` of the insertion's largest are counted but
not tested (the front force reaches its floor at each specimen's own
depth), and so are those of a deceleration into a stop (:data:`TURN_MARGIN`).

Levels, tested at most every ``test_period`` s of stamps (:func:`.stats.excess_test`):

- **ERROR** (``free``): the residual's excess variance or mean is significant (``z >
  z_threshold``) and its size beyond the noise is more than ``min_size`` noise units;
- **ERROR** (in contact): the same for what the region's specimen terms (a scale of the model
  force, and while cutting a constant) leave: a specimen's own stiffness, rupture force or
  rupture point (SPEC section 4: variability, not an effect) do not raise it;
- **WARN**: the raw residual is significant but the specimen terms explain it, with a scale
  more than ``specimen_tolerance`` off 1 (the parameters may be off for this tissue); at the
  rupture, whose point every specimen moves, the level is at most WARN and the largest
  residuals of the window are left out (a drop one sample early or late).

A level must hold for ``hold_time`` s of stamps before a :class:`MismatchEvent` is made (once
per episode and level, and again when its size has grown by :data:`GROWTH`). Its shape (bias,
slope over depth, correlation with speed and acceleration) comes from the sums; its periodicity and
the library effects that match best (:func:`.screen.screen`) from the episode's samples, off the
caller's thread when an ``executor`` is given. Nothing here imports ROS.
"""

from collections import deque
from dataclasses import dataclass, field
import math

import numpy as np

from .screen import screen
from .stats import excess_test, NoiseMeter, OFF_CRUISE, period_of, Sums, TERMS
from ..diagnose.regions import MIN_FREE
from ..model import phases as ph

REGIONS = ('free', 'deformation', 'rupture', 'cutting')
FREE, DEFORMATION, RUPTURE, CUTTING = range(4)
#: diagnostic levels (diagnostic_msgs/DiagnosticStatus and tissue_force_msgs/Mismatch)
OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = ('OK', 'WARN', 'ERROR')

REGION_OF_PHASE = {ph.FREE: FREE, ph.EXITED: FREE, ph.DEFORMATION: DEFORMATION,
                   ph.PUNCTURING: DEFORMATION, ph.CUTTING: CUTTING, ph.BEHIND_FRONT: CUTTING}
_RUPTURE_EVENTS = (1 << ph.EV_FRACTURE) | (1 << ph.EV_PUNCTURE)
_CONTACT_EVENT = 1 << ph.EV_CONTACT
#: the tip left the tissue after the rupture: the insertion is over (the next one is another
#: trial, with a specimen of its own, SPEC section 4, even where the model's site stays cut)
_EXIT_EVENT = 1 << ph.EV_EXIT
NS = 1_000_000_000
#: while cutting inwards, samples whose model force is below this fraction of the insertion's
#: largest are left out of the test: the front force falls to its floor there, and a specimen
#: that ruptured elsewhere reaches it at its own depth (a kink no specimen term follows; a
#: front offset larger than this fraction still shows there, see docs/force_node.md)
FLOOR_GUARD = 0.1
#: the aligned samples this long (s) before the prediction's first advance off the cruise are
#: left out of the test with the deceleration's (the prediction's speed and the measured state
#: may be a few input periods apart; the cutting law changes fast with the speed there)
TURN_MARGIN = 0.1
#: an episode's mismatch is reported again at the same level once its size has grown by this
#: factor since the last report
GROWTH = 2.0


@dataclass
class WatchConfig:
    """
    Settings of the watcher (the node's ``watch.*`` parameters).

    Attributes
    ----------
    noise_n : noise standard deviation of the measured axial force, N; 0 = measured out of
        contact (after :data:`..diagnose.regions.MIN_FREE` samples)
    z_threshold : test statistic a region must pass
    min_size : RMS beyond the noise a region must have, noise units
    hold_time : time a level must hold before an event, s
    rupture_window : half-width of the rupture region around a fracture or puncture, s
    specimen_tolerance : a specimen scale within this fraction of 1 raises no WARN
    history : predictions kept for the alignment, s
    max_gap : longest gap between two predictions a sample is interpolated across, s
    test_period : least time between two tests of one region, s
    screen : run the effect screen for each event
    max_site_samples : aligned samples kept per insertion for the screen

    """

    noise_n: float = 0.0
    z_threshold: float = 5.0
    min_size: float = 1.5
    hold_time: float = 0.2
    rupture_window: float = 0.3
    specimen_tolerance: float = 0.1
    history: float = 0.5
    max_gap: float = 0.05
    test_period: float = 0.05
    screen: bool = True
    max_site_samples: int = 1 << 17


@dataclass
class MismatchEvent:
    """
    A region whose residual stayed significant: where, how large, what shape, which effects.

    Attributes
    ----------
    region, region_name : :data:`REGIONS` index and name
    level : :data:`WARN` or :data:`ERROR`
    stamp_ns : stamp of the sample that completed the test, ns
    t_from_ns, t_to_ns : the episode's first and last stamp, ns
    depth_from, depth_to : the episode's depth range, m
    n : samples of the episode
    noise_n : the noise level used, N
    size : RMS of the residual beyond the noise, noise units (after the specimen terms for
        ERROR in contact, before them for WARN)
    z : the test statistic
    bias_n, bias_noise : mean residual, N and noise units
    slope_n_per_m : least-squares slope of the residual over depth, N/m
    corr_speed, corr_accel : correlation of the residual with speed and acceleration
    period_s, period_depth_m : dominant period in time (s) and in depth (m), 0: none
    specimen_scale, specimen_offset_n : the specimen terms fitted (1 and 0: none)
    shape : words for the shape (``bias``, ``slope over depth``, ``follows speed``, ...)
    effects : the best :class:`.screen.Match`es, best first
    detail : one sentence

    """

    region: int
    level: int
    stamp_ns: int
    t_from_ns: int
    t_to_ns: int
    depth_from: float
    depth_to: float
    n: int
    noise_n: float
    size: float
    z: float
    bias_n: float
    slope_n_per_m: float
    corr_speed: float
    corr_accel: float
    specimen_scale: float = 1.0
    specimen_offset_n: float = 0.0
    period_s: float = 0.0
    period_depth_m: float = 0.0
    shape: list = field(default_factory=list)
    effects: list = field(default_factory=list)
    detail: str = ''

    @property
    def region_name(self) -> str:
        """Return the region's name."""
        return REGIONS[self.region]

    @property
    def bias_noise(self) -> float:
        """Return the mean residual in noise units."""
        return self.bias_n / self.noise_n if self.noise_n > 0 else 0.0

    def sentence(self) -> str:
        """Return one sentence describing the mismatch."""
        dur = (self.t_to_ns - self.t_from_ns) * 1e-9
        text = (f'{LEVEL_NAMES[self.level]} {self.region_name}: residual {self.size:.2g} x the '
                f'noise ({self.noise_n:.3g} N) beyond it over {dur:.3g} s at '
                f'{self.depth_from * 1e3:.3g}-{self.depth_to * 1e3:.3g} mm')
        if self.shape:
            text += '; ' + ', '.join(self.shape)
        if self.level == WARN and self.region != FREE:
            text += (f'; a specimen scale {self.specimen_scale:.3g} explains it '
                     '(parameters off for this tissue?)')
        if self.effects:
            text += '; matches ' + ', '.join(f'{m.effect} ({m.score:.0%})'
                                             for m in self.effects)
        return text


class _Region:
    """One region's state: its episode sums, lifetime sums, level and test times."""

    def __init__(self) -> None:
        self.episode = Sums()
        self.n = 0
        self.r = 0.0
        self.rr = 0.0
        self.level = OK          # the level of the episode's last test
        self.emitted = OK        # the highest level sent for the episode
        self.since = [None, None, None]
        self.tested_ns = None
        self.last = None         # the episode's last test
        self.f_max = 0.0         # the episode's largest model force, N
        self.emitted_size = 0.0  # the size of the episode's last event

    def end_episode(self) -> None:
        self.episode.clear()
        self.f_max = 0.0
        self.emitted_size = 0.0
        self.level = self.emitted = OK
        self.since = [None, None, None]
        self.tested_ns = None
        self.last = None


class MismatchWatcher:
    """
    Align measured samples with the model's predictions and test each region; see the module.

    :param config: the :class:`WatchConfig`
    :param model: the model for the effect screen (:class:`..model.base.Model`), or None
    :param executor: a ``concurrent.futures`` executor for the screen (None: in the caller)
    """

    def __init__(self, config: WatchConfig = None, model=None, executor=None) -> None:
        self.config = config or WatchConfig()
        self.model = model
        self.executor = executor
        self.noise = NoiseMeter()
        self.regions = [_Region() for _ in REGIONS]
        self._pred = deque()            # (t_ns, x, v, f, region, w, q, off-cruise advance)
        self._pending = deque()         # measured (t_ns, axial, extra)
        self._held = deque()            # aligned, uncommitted: [t, r, f, x, v, a, g, region, w,
        #                                 q, off-cruise advance]
        self._aligned = []              # (t_ns, r, f, extra) for the caller to publish
        self._boundaries = deque()      # (t_ns, kind) applied when committing past them
        self._events = []               # (event, future or None, snapshot)
        self.rupture_from = self.rupture_until = -1
        self._last_aligned = None       # (t_ns, v, f, x) of the previous aligned sample
        self._front = None              # [x_c, F_front, fastest advance, off-cruise force,
        #                                 the last prediction off the cruise]
        self._committed_region = None
        self.counts = {'measured': 0, 'aligned': 0, 'too_old': 0, 'gap': 0, 'events': 0,
                       'overflow': 0}
        self.last_event = None
        self._window_level = OK         # the highest level since the last diagnostics
        self._site = _SiteBuffer(self.config.max_site_samples)
        self.configure()

    def configure(self, config: WatchConfig = None) -> None:
        """Take ``config`` (default: the current one, changed in place) into use."""
        if config is not None:
            self.config = config
        c = self.config
        self._w_ns = int(c.rupture_window * NS)
        self._hist_ns = int(c.history * NS)
        self._gap_ns = int(c.max_gap * NS)
        self._test_ns = int(c.test_period * NS)
        self._turn_ns = int(TURN_MARGIN * NS)

    # --- input ----------------------------------------------------------------------------
    def predict(self, t_ns: int, x: float, v: float, force: float, phase: int,
                events: int = 0) -> None:
        """
        Add the prediction of one tick and align the measured samples it brackets.

        :param t_ns: tick stamp, ns; :param x: depth, m; :param v: speed, m/s
        :param force: the model's axial force, N; :param phase: the model phase
        :param events: the step's event bit mask (CONTACT starts an insertion; FRACTURE and
            PUNCTURE mark the rupture window)
        """
        region = REGION_OF_PHASE.get(phase)
        if region is None:
            return
        pred = self._pred
        if pred and t_ns <= pred[-1][0]:
            if t_ns < pred[-1][0]:
                self.time_jumped()
            else:
                pred.pop()
        if events:
            if events & (_CONTACT_EVENT | _EXIT_EVENT):
                self._boundaries.append((t_ns, 'contact'))
                self._front = None
            if events & _RUPTURE_EVENTS:
                w = self._w_ns
                self.rupture_from, self.rupture_until = t_ns - w, t_ns + w
                for h in self._held:
                    if h[0] >= self.rupture_from:
                        h[7] = RUPTURE
                self._front = [x, force, v, 0.0, False]
        if region == CUTTING:
            w, q, turn = self._front_terms(x, v, force, phase)
            if turn and not self._front[4]:
                # the speed leaves the cruise: the samples just before are in the turn too (a
                # measured state a few input periods ahead of the prediction's speed)
                since = t_ns - self._turn_ns
                for h in reversed(self._held):
                    if h[0] < since:
                        break
                    h[10] = True
            self._front[4] = turn
        else:
            w, q, turn = (1.0 if force > 0.0 else 0.0), 0.0, False
        pred.append((t_ns, x, v, force, region, w, q, turn))
        oldest = t_ns - self._hist_ns
        while pred[0][0] < oldest:
            pred.popleft()
        if self._pending:
            self._align()
        if self._held and self._held[0][0] <= t_ns - self._w_ns:
            self._commit(t_ns - self._w_ns)
        elif self.regions[RUPTURE].episode.n and t_ns - self._w_ns > self.rupture_until:
            self._commit(t_ns - self._w_ns)

    def _front_terms(self, x: float, v: float, force: float, phase: int) -> tuple:
        """
        Return ``(w, q, off)`` of a cutting prediction: front fraction, off-cruise force, flag.

        At the front (the model's CUTTING phase) ``w`` is 1 and the front force is the model's;
        an advance slower than :data:`.stats.OFF_CRUISE` of the episode's fastest (``off``:
        the deceleration into a stop) adds its change of the model force to ``q``; a stopped
        tool adds nothing (the front holds; the cutting law's viscous part is gone at speed 0).
        Behind the front ``w = F / F_front`` (the force releases with the unloading, and with
        it a specimen's front offset) and ``q`` releases with it.
        """
        fr = self._front
        if fr is None:
            fr = self._front = [x, force, v if v > 0.0 else 0.0, 0.0, False]
        if phase != ph.BEHIND_FRONT:
            off = False
            if x > fr[0] and v > 0.0:
                if v > fr[2]:
                    fr[2] = v
                elif v < OFF_CRUISE * fr[2]:
                    fr[3] += force - fr[1]
                    off = True
                fr[0] = x
            fr[1] = force
            return (1.0 if force > 0.0 else 0.0), fr[3], off
        w = force / fr[1] if fr[1] > 0.0 else 0.0
        w = 0.0 if w < 0.0 else (1.0 if w > 1.0 else w)
        return w, fr[3] * w, False

    def measured(self, t_ns: int, axial: float, extra=None) -> None:
        """Queue one measured sample: stamp ns, axial force N (+ resisting), anything else."""
        self.counts['measured'] += 1
        pending = self._pending
        if len(pending) >= 10000:
            pending.popleft()
            self.counts['overflow'] += 1
        pending.append((t_ns, axial, extra))
        if self._pred and t_ns <= self._pred[-1][0]:
            self._align()

    def site_reset(self, t_ns: int = None) -> None:
        """Take note that the node reset the site (intact again): the insertion's episodes end."""
        self._flush()
        self._boundaries.append((t_ns if t_ns is not None else -1, 'reset'))
        self._apply_boundaries(math.inf)
        self._front = None

    def time_jumped(self) -> None:
        """Time went back: forget predictions and queued samples (the noise level stays)."""
        self._pred.clear()
        self._pending.clear()
        self._flush()
        self._boundaries.clear()
        self._boundaries.append((-1, 'reset'))
        self._apply_boundaries(math.inf)
        self.rupture_from = self.rupture_until = -1
        self._last_aligned = None
        self._front = None

    def take_aligned(self) -> list:
        """Return and forget the aligned samples ``(t_ns, residual N, model N, extra)``."""
        out, self._aligned = self._aligned, []
        return out

    # --- alignment ------------------------------------------------------------------------
    def _align(self) -> None:
        pred = self._pred
        pending = self._pending
        newest = pred[-1][0]
        oldest = pred[0][0]
        gap = self._gap_ns
        while pending and pending[0][0] <= newest:
            t_m, axial, extra = pending.popleft()
            if t_m < oldest:
                self.counts['too_old'] += 1
                continue
            k = len(pred) - 1
            while k > 0 and pred[k][0] > t_m:
                k -= 1
            a = pred[k]
            if a[0] == t_m or k == len(pred) - 1:
                x, v, f, region, fw, fq, turn = a[1], a[2], a[3], a[4], a[5], a[6], a[7]
            else:
                b = pred[k + 1]
                span = b[0] - a[0]
                if span > gap:
                    self.counts['gap'] += 1
                    continue
                w = (t_m - a[0]) / span
                x = a[1] + w * (b[1] - a[1])
                v = a[2] + w * (b[2] - a[2])
                f = a[3] + w * (b[3] - a[3])
                fw = a[5] + w * (b[5] - a[5])
                fq = a[6] + w * (b[6] - a[6])
                turn = a[7] or b[7]
                region = a[4]
            if self.rupture_from <= t_m <= self.rupture_until:
                region = RUPTURE
            last = self._last_aligned
            acc = slope = 0.0
            if last is not None and t_m > last[0]:
                acc = (v - last[1]) / ((t_m - last[0]) * 1e-9)
                dx = x - last[3]
                if dx > 1e-7 or dx < -1e-7:
                    slope = (f - last[2]) / dx
            self._last_aligned = (t_m, v, f, x)
            r = axial - f
            self.counts['aligned'] += 1
            self._held.append([t_m, r, f, x, v, acc, slope, region, fw, fq, turn])
            self._aligned.append((t_m, r, f, extra))

    # --- committing -----------------------------------------------------------------------
    def _flush(self) -> None:
        self._commit(math.inf)

    def _apply_boundaries(self, t_ns) -> None:
        b = self._boundaries
        while b and b[0][0] <= t_ns:
            _, kind = b.popleft()
            for k in (DEFORMATION, RUPTURE, CUTTING):
                self.regions[k].end_episode()
            self._site.restart(kind == 'reset')
            if kind == 'reset':     # a new site (or time line): the free visit ends too
                if self._committed_region == FREE:
                    self.noise.end_visit()
                self.regions[FREE].end_episode()
                self._committed_region = None
                self._last_aligned = None

    def _commit(self, upto_ns) -> None:
        held = self._held
        while held and held[0][0] <= upto_ns:
            row = held.popleft()
            if self._boundaries and self._boundaries[0][0] <= row[0]:
                self._apply_boundaries(row[0])
            self._commit_one(*row)
        # a rupture window that has closed is judged at once
        rupt = self.regions[RUPTURE]
        if rupt.episode.n and upto_ns > self.rupture_until:
            self._judge_rupture(min(upto_ns, self.rupture_until))

    def _commit_one(self, t, r, f, x, v, a, g, region, w=None, q=0.0, turn=False) -> None:
        prev = self._committed_region
        if region != prev:
            if prev == FREE:
                self.noise.end_visit()
            if region == FREE:
                self.regions[FREE].end_episode()
            if prev == RUPTURE:
                self._judge_rupture(t)
        self._committed_region = region
        if region == FREE:
            self.noise.add(r)
        reg = self.regions[region]
        if f > reg.f_max:
            reg.f_max = f
        if region != CUTTING or v <= 0.0 or (f >= FLOOR_GUARD * reg.f_max and not turn):
            reg.episode.add(t, r, f, x, v, a, g, w, q)
        reg.n += 1
        reg.r += r
        reg.rr += r * r
        if not self._site.add(t, x, v, f, r, g, region, w, q):
            self.counts['overflow'] += 1
        if region == RUPTURE:
            return      # judged when its window closes (_judge_rupture)
        if reg.tested_ns is None or t - reg.tested_ns >= self._test_ns:
            reg.tested_ns = t
            self._test(region, t)

    # --- tests ----------------------------------------------------------------------------
    def sigma(self):
        """Return ``(sigma N, relative variance of sigma^2, n_eff factor)`` or None."""
        cfg = self.config
        if cfg.noise_n > 0:
            return cfg.noise_n, 0.0, self.noise.n_eff_factor() if self.noise.dof > 10 else 1.0
        if self.noise.samples() < MIN_FREE:
            return None
        return self.noise.sigma(), self.noise.rel_var(), self.noise.n_eff_factor()

    def _candidate(self, region, s: Sums):
        """Return ``(level, raw test, adjusted test)`` of the sums ``s`` of ``region``."""
        noise = self.sigma()
        if noise is None:
            return OK, None, None
        sigma, rel, g = noise
        cfg = self.config
        raw = excess_test(s, sigma, (), g, rel)
        if region == FREE:
            return (ERROR if raw.significant(cfg.z_threshold, cfg.min_size, bias=True)
                    else OK), raw, raw
        adj = excess_test(s, sigma, TERMS[REGIONS[region]], g, rel)
        scale_off = abs(adj.coefficients.get('F', 0.0)) > cfg.specimen_tolerance
        if adj.significant(cfg.z_threshold, cfg.min_size):
            level = ERROR
        elif raw.significant(cfg.z_threshold, cfg.min_size) and scale_off:
            level = WARN
        else:
            level = OK
        if region == RUPTURE:
            level = OK          # statistics only (_judge_rupture)
        return level, raw, adj

    def _test(self, region, t) -> None:
        reg = self.regions[region]
        level, raw, adj = self._candidate(region, reg.episode)
        reg.level = level
        reg.last = (raw, adj)
        hold = int(self.config.hold_time * NS)
        due = OK
        for lv in (WARN, ERROR):
            if level >= lv:
                if reg.since[lv] is None:
                    reg.since[lv] = t
                if t - reg.since[lv] >= hold:
                    due = lv
            else:
                reg.since[lv] = None
        test = adj if due == ERROR else raw
        grown = due and due == reg.emitted and test.size >= GROWTH * reg.emitted_size
        if due > reg.emitted or grown:
            reg.emitted = due
            reg.emitted_size = test.size
            self._emit(region, due, t, reg.episode, raw, adj)

    def _judge_rupture(self, t) -> None:
        """
        Test a closed rupture window, without its largest residuals, for the statistics only.

        Every specimen ruptures at its own point (SPEC section 4: variability, not an effect):
        the measured drop comes a few samples to tenths of a second before or after the
        model's, so the window's residual is large on clean recordings too. Its figures go to
        /diagnostics; it raises no event (an effect that shows at the rupture, a delay, shows
        in the deformation before it as well).
        """
        reg = self.regions[RUPTURE]
        rows = self._site.rows(RUPTURE, reg.episode.t0, reg.episode.t1)
        if rows is not None and rows[0].size >= 3:
            tt, x, v, f, r, a, g, w, q = rows
            k = min(rows[0].size - 2, max(3, int(0.02 * rows[0].size)))
            keep = np.ones(tt.size, dtype=bool)
            keep[np.argpartition(np.abs(r), -k)[-k:]] = False
            s = Sums.of(tt[keep], r[keep], f[keep], x[keep], v[keep], a[keep], g[keep],
                        w[keep], q[keep])
            _, raw, adj = self._candidate(RUPTURE, s)
            reg.last = (raw, adj)
        reg.episode.clear()

    # --- events ---------------------------------------------------------------------------
    def _emit(self, region, level, t, s: Sums, raw, adj) -> None:
        sigma = self.sigma()[0]
        test = adj if level == ERROR else raw
        coefs = adj.coefficients if adj is not None else {}
        ev = MismatchEvent(
            region=region, level=level, stamp_ns=int(t), t_from_ns=int(s.t0), t_to_ns=int(s.t1),
            depth_from=float(s.x0), depth_to=float(s.x1), n=int(s.n), noise_n=float(sigma),
            size=float(test.size), z=float(test.z), bias_n=float(s.mean()),
            slope_n_per_m=float(s.slope_over_depth()), corr_speed=s.corr('v'),
            corr_accel=s.corr('a'), specimen_scale=1.0 + coefs.get('F', 0.0),
            specimen_offset_n=coefs.get('1', 0.0))
        mean_sq = s.rr / s.n if s.n else 0.0
        if s.n and s.mean() ** 2 >= 0.5 * mean_sq:
            ev.shape.append('bias')
        for key, word in (('x', 'slope over depth'), ('v', 'follows speed'),
                          ('a', 'follows acceleration')):
            if s.corr(key) ** 2 >= 0.5:
                ev.shape.append(word)
        snap = self._site.snapshot(region, s.t0, s.t1)
        future = None
        if self.executor is not None:
            future = self.executor.submit(self._finish, ev, snap)
        else:
            self._finish(ev, snap)
        self._events.append((ev, future))
        self.counts['events'] += 1
        self._window_level = max(self._window_level, level)

    def _finish(self, ev: MismatchEvent, snap) -> MismatchEvent:
        """Add the periodicity and the effect screen to ``ev`` (any thread); return it."""
        if snap is not None:
            tt, x, v, f, r, g, w, q, mask = snap
            period = period_of(r[mask], tt[mask])
            ev.period_s = float(period or 0.0)
            depth = period_of(r[mask], x[mask])
            ev.period_depth_m = float(depth or 0.0)
            if period or depth:
                ev.shape.append('periodic')
            if self.config.screen and self.model is not None:
                terms = () if ev.level == WARN else TERMS[REGIONS[ev.region]]
                try:
                    ev.effects = screen(self.model, tt, x, v, r, mask, terms=terms,
                                        model_force=f, model_slope=g, period_s=period,
                                        front=w, off_cruise=q)
                except Exception:  # noqa: B902 - a screen failure must not lose the event
                    ev.effects = []
        ev.detail = ev.sentence()
        return ev

    def poll(self) -> list:
        """Return the events whose screen has finished (in the order they were made)."""
        out = []
        while self._events:
            ev, future = self._events[0]
            if future is not None:
                if not future.done():
                    break
                try:
                    ev = future.result()
                except Exception:  # noqa: B902
                    ev.detail = ev.sentence()
            self._events.pop(0)
            self.last_event = ev
            out.append(ev)
        return out

    # --- reporting ------------------------------------------------------------------------
    def level(self) -> int:
        """Return the highest level of an open episode or of an event since the last call."""
        lv = max([self._window_level] + [r.emitted for r in self.regions])
        self._window_level = OK
        return lv

    def region_values(self) -> list:
        """Return ``[(key, value text)]`` of each region's running statistics."""
        noise = self.sigma()
        sigma = noise[0] if noise else math.nan
        out = []
        for name, reg in zip(REGIONS, self.regions):
            mean = reg.r / reg.n if reg.n else 0.0
            rms = math.sqrt(reg.rr / reg.n) if reg.n else 0.0
            last = reg.last
            test = None if last is None or last[0] is None else \
                (last[1] if reg.level == ERROR or name == 'free' else last[0])
            out += [(f'watch_{name}_count', str(reg.n)),
                    (f'watch_{name}_bias_n', f'{mean:.6g}'),
                    (f'watch_{name}_rms_n', f'{rms:.6g}'),
                    (f'watch_{name}_rms_noise', f'{rms / sigma:.6g}' if sigma > 0 else 'nan'),
                    (f'watch_{name}_episode_z', f'{test.z:.6g}' if test else '0'),
                    (f'watch_{name}_episode_size_noise', f'{test.size:.6g}' if test else '0'),
                    (f'watch_{name}_level', LEVEL_NAMES[reg.emitted])]
        return out


class _SiteBuffer:
    """The aligned samples of the current insertion (for the screen), in numpy columns."""

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.cols = np.zeros((9, min(self.capacity, 4096)))   # t s, x, v, f, r, g, region, w, q
        self.acc = np.zeros(self.cols.shape[1])
        self.n = 0
        self.t0_ns = None

    def restart(self, reset_time: bool) -> None:
        self.n = 0
        if reset_time:
            self.t0_ns = None

    def add(self, t, x, v, f, r, g, region, w=None, q=0.0) -> bool:
        if self.t0_ns is None:
            self.t0_ns = t
        n = self.n
        if n >= self.cols.shape[1]:
            if n >= self.capacity:
                return False
            grow = min(self.capacity, 2 * self.cols.shape[1])
            cols = np.zeros((9, grow))
            cols[:, :n] = self.cols[:, :n]
            self.cols = cols
        c = self.cols
        c[0, n] = (t - self.t0_ns) * 1e-9
        c[1, n] = x
        c[2, n] = v
        c[3, n] = f
        c[4, n] = r
        c[5, n] = g
        c[6, n] = region
        c[7, n] = (1.0 if f > 0.0 else 0.0) if w is None else w
        c[8, n] = q
        self.n = n + 1
        return True

    def _window(self, t0_ns, t1_ns):
        c = self.cols[:, :self.n]
        lo = (t0_ns - self.t0_ns) * 1e-9 - 1e-12
        hi = (t1_ns - self.t0_ns) * 1e-9 + 1e-12
        return c, (c[0] >= lo) & (c[0] <= hi)

    def rows(self, region, t0_ns, t1_ns):
        """Return ``(t_ns, x, v, f, r, a, g, w, q)`` of ``region``'s samples in ``[t0, t1]``."""
        if self.t0_ns is None or not self.n:
            return None
        c, m = self._window(t0_ns, t1_ns)
        m &= c[6] == region
        if not m.any():
            return None
        t = c[0, m]
        v = c[2, m]
        a = np.zeros_like(v)
        if v.size > 1:
            dt = np.diff(t)
            a[1:] = np.divide(np.diff(v), dt, out=np.zeros_like(dt), where=dt > 0)
        t_ns = (self.t0_ns + np.round(t * 1e9)).astype(np.int64)
        return (t_ns, c[1, m].copy(), v.copy(), c[3, m].copy(), c[4, m].copy(), a,
                c[5, m].copy(), c[7, m].copy(), c[8, m].copy())

    def snapshot(self, region, t0_ns, t1_ns):
        """Return copies ``(t s, x, v, f, r, g, w, q, episode mask)`` of the buffer, or None."""
        if self.t0_ns is None or not self.n:
            return None
        c, m = self._window(t0_ns, t1_ns)
        m &= c[6] == region
        if m.sum() < 3:
            return None
        c = c.copy()
        return c[0], c[1], c[2], c[3], c[4], c[5], c[7], c[8], m
