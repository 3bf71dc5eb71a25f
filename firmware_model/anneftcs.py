"""ANNEFTCS: sliding mode control with an on-line RBF estimator of the fault change rate.

Continuous-time law of the paper (eqs. 2, 3, 4, 9, 10, A6, 24)::

    s    = c1 x1' + x2' + fhat + c2 x1                      (2)
    fhat = W^T phi(z)                                        (3), (9)
    u    = Q(x)^-1 (u1 + u2)                                 (10)
    u1   = -G(x) - c1 x2 - fhat - c2 x1
    u2'  = -c1 W^T phi(z) - k sgn(s)
    W'   = (1/gamma) s phi(z)                                (A6), (13)
    sgn(s) ~ s / (|s| + delta)                               (24)

Discretisation at the fixed sample period Ts (the paper leaves it open). At sample k
the controller knows only x1(k), x2(k), its own past values and the nominal G, Q:

* **Derivatives** are backward differences of consecutive samples,
  ``x1'(k) = (x1(k) - x1(k-1)) / Ts`` and likewise for x2. Under the zero-order hold
  these are the exact means of the derivatives over the last period, so s is a
  *measured* surface: a mismatch between plant and nominal model shows up in s and
  is fought by the sliding term instead of being assumed away.
* **Fault estimate** d_hat is the residual of the first state equation,
  ``d_hat(k) = (x1(k) - x1(k-1)) / Ts - (x2(k) + x2(k-1)) / 2``: the trapezoidal mean
  of x2 over the period makes it second-order accurate for a smooth fault. It is the
  third network input, delayed one sample as in eq. (23): ``z(k) = [x1, x2, d_hat(k-1)]``.
* **A gap.** When the previous sample is ``periods`` plant periods back (``step(...,
  periods=n)``: samples in between were lost), the differences and the trapezoid are
  taken over ``n Ts``, the time that really passed: ``x1'(k) = (x1(k) - x1(k-n)) / (n Ts)``,
  ``d_hat(k) = x1'(k) - (x2(k) + x2(k-n)) / 2``. Still the exact means of the derivatives
  over the interval (the held command makes the state smooth across it); only the
  trapezoid loses accuracy as n grows, so the caller restarts the history beyond a few.
* **No consecutive previous sample** (after ``reset()`` or ``restart_history()``,
  e.g. when the bridge leaves its safe state) there is nothing to difference. The
  surface is then taken from its closed-loop identity (A3), ``s = c1 f + u2``, with
  the last fault estimate for f; this is what s would measure under the law, and it
  avoids the derivative kick a stale difference would give.
* **Integration** of u2 and W is forward Euler: the update uses only sample-k
  quantities and takes effect from sample k+1, so u(k) is not delayed by a solve. It is
  one controller period per step, also after a gap (see ``step``).
* Optional **projection** of W onto ``||W|| <= M`` (the set Omega_f of eq. 6) and
  optional **saturation** ``|u| <= u_max``; both are off by default, as in the paper.

Beyond the paper (both off by default; off, every step is bit-identical to the paper's law):

* **Leakage** in the weight law (``leakage``, ``leakage_gain``). Under a constant fault
  (f' = 0) the output obeys ``y'' + c1 y' + c2 y = s + f' - fhat`` (eq. 14), so y settles
  at ``(s - fhat) / c2``, about ``-fhat / c2`` since s is small (Sec. 5.2: fhat 0.55, s -0.04,
  y -0.017). Law (A6) moves W only in proportion to s, and with s ~ 0 the weights, hence
  fhat, stay wherever the fault's transient left them: nothing in (A6) says "no change rate
  is seen, forget it". (The loop's only equilibrium is fhat = 0, but it is reached through
  the slow mode of the s-W loop, a time constant of some 12 s on Sec. 5.2.) Leakage is the
  textbook cure for parameter drift without persistent excitation:

  - ``"sigma"``, the fixed sigma-modification of Ioannou & Kokotovic (1983, *Adaptive
    Systems with Reduced Models*, Springer LNCIS 47; 1984, "Instability analysis and
    improvement of robustness of adaptive control", Automatica 20(5)), in the form of
    Ioannou & Sun, *Robust Adaptive Control* (1996), ch. 8:
    ``W' = (1/gamma) (s phi(z) - sigma W)``. With s ~ 0 every weight decays at the rate
    ``sigma / gamma``, so fhat returns to 0, the change rate of a constant fault. The
    price is a bias of the estimate under a sustained f' (the leak pulls toward 0); on
    Sec. 5.2 it is outweighed by forgetting the stale estimate (sigma = 2: RMS y over
    [22, 30) 0.0113, the paper's law 0.0186).
  - ``"e"``, the e-modification of Narendra & Annaswamy (1987, "A new adaptive law for
    robust adaptation without persistent excitation", IEEE TAC 32(2), 134-145):
    ``W' = (1/gamma) (s phi(z) - nu |s| W)``. Its leak scales with |s| and so fades out
    exactly where the offset lives (s -> 0): what is left depends on where the weights
    happen to be when |s| dies away, not on nu in any monotone way (Sec. 5.2, mean y over
    [18, 20) for nu = 0.3, 0.5, 1, 2, 3: +0.0006, +0.0107, +0.0085, -0.0029, -0.0123).
    Offered for comparison and for its boundedness property, not as the offset's cure.

  Discretised like (A6), forward Euler: ``W(k+1) = r W(k) + Ts (1/gamma) s phi`` with
  ``r = 1 - Ts (1/gamma) sigma`` (sigma) or ``1 - Ts (1/gamma) nu |s|`` (e), and r held at
  ``>= 0``: the continuous leak ``exp(-rate Ts)`` lies in (0, 1], and a negative r would
  flip the weights' sign instead of shrinking them (e-mod under a large |s|).
* **Anti-windup** of the u2 integrator under ``u_max`` (``anti_windup``,
  ``anti_windup_time``), after Astrom & Rundqwist (1989, "Integrator windup and how to
  avoid it", Proc. American Control Conference, 1693-1698) and Astrom & Hagglund (2006,
  *Advanced PID Control*, ISA, ch. 3, integrator windup). With ``v = u1 + u2`` the command
  before saturation and ``v_sat = Q u_sat`` what the plant actually gets, the law of u2
  (10) keeps integrating while ``v != v_sat`` and must later unwind what it piled up (on
  Sec. 5.2 with u_max = 12: |u2| reaches 415 and the loop is lost). ``"conditional"`` (conditional integration,
  clamping) holds u2 on a saturated step whose increment would push v further beyond the
  limit; ``"back_calculation"`` adds ``(v_sat - v) / Tt`` to u2', pulling v back to the
  limit with the tracking time ``Tt = anti_windup_time`` (``Tt >= Ts``: ``Tt = Ts`` resets
  u2 to the limit in one step). Both act only on saturated steps.
* ``integrator = false`` (an ablation switch, default true) keeps u2 at 0: no switching
  term and no integrated estimate, only u1, so a study can tell what u2 contributes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from firmware_model.diagnostics import Diagnostics
from firmware_model.params import Field, ParamError, non_negative, positive, read_table
from firmware_model.plant_models import ModelError, NominalModel
from firmware_model.rbf import MAX_CENTRES, RbfLayout, initial_weights
from firmware_model.sign import SIGN_FUNCTIONS

LEAKAGES = ("none", "sigma", "e")
ANTI_WINDUPS = ("none", "conditional", "back_calculation")

_FIELDS: dict[str, Field] = {
    "c1": Field("float", positive, "a number > 0"),
    "c2": Field("float", positive, "a number > 0"),
    "k": Field("float", positive, "a number > 0"),
    "learning_rate": Field("float", positive, "a number > 0 (1/gamma)"),
    "delta": Field("float", positive, "a number > 0", default=0.05),
    "sign": Field("str", lambda v: v in SIGN_FUNCTIONS, "'smooth' or 'true'", default="smooth"),
    "centres": Field("int", lambda v: 1 <= v <= MAX_CENTRES, f"a whole number from 1 to {MAX_CENTRES} (MAX_CENTRES)"),
    "z_min": Field("vector", None, "a list of 3 numbers", length=3),
    "z_max": Field("vector", None, "a list of 3 numbers, each above z_min", length=3),
    "sigma": Field("float", positive, "a number > 0"),
    "seed": Field("int", lambda v: v >= 0, "a whole number >= 0", default=0),
    "weight_init_max": Field("float", non_negative, "a number >= 0", default=0.001),
    "weight_bound": Field("optional_float", positive, "a number > 0 (omit for none)", default=None),
    "u_max": Field("optional_float", positive, "a number > 0 (omit for none)", default=None),
    "leakage": Field("str", lambda v: v in LEAKAGES, "'none', 'sigma' or 'e'", default="none"),
    "leakage_gain": Field(
        "float", non_negative, "a number >= 0 (sigma, or nu of e-modification)", default=0.0
    ),
    "anti_windup": Field(
        "str", lambda v: v in ANTI_WINDUPS, "'none', 'conditional' or 'back_calculation'", default="none"
    ),
    "anti_windup_time": Field("float", positive, "a number > 0 (s, the tracking time Tt)", default=0.1),
    "integrator": Field("bool", None, "true or false", default=True),
}


@dataclass(frozen=True)
class AnneftcsParams:
    """Design parameters; nothing here changes while the controller runs."""

    ts: float
    model: NominalModel
    c1: float
    c2: float
    k: float
    learning_rate: float
    delta: float
    sign: str
    rbf: RbfLayout
    seed: int
    weight_init_max: float
    weight_bound: float | None
    u_max: float | None
    # Beyond the paper (see the module docstring); the defaults are the paper's law.
    leakage: str = "none"
    leakage_gain: float = 0.0
    anti_windup: str = "none"
    anti_windup_time: float = 0.1

    def __post_init__(self) -> None:
        """Refuse option combinations that would silently do nothing or go unstable."""
        if self.leakage not in LEAKAGES:
            raise ParamError("leakage", "'none', 'sigma' or 'e'", self.leakage)
        if self.leakage != "none" and not self.leakage_gain > 0.0:
            raise ParamError(
                "leakage_gain", f"a number > 0 with leakage = '{self.leakage}'", self.leakage_gain
            )
        if self.leakage == "sigma" and not self.ts * self.learning_rate * self.leakage_gain < 1.0:
            # The per-step factor 1 - Ts (1/gamma) sigma would be <= 0: no memory, or a sign flip.
            limit = 1.0 / (self.ts * self.learning_rate)
            raise ParamError(
                "leakage_gain", f"a number < 1 / (ts learning_rate) = {limit:g}", self.leakage_gain
            )
        if self.anti_windup not in ANTI_WINDUPS:
            raise ParamError("anti_windup", "'none', 'conditional' or 'back_calculation'", self.anti_windup)
        if self.anti_windup != "none" and self.u_max is None:
            raise ParamError(
                "anti_windup", "'none' unless u_max is set (nothing saturates)", self.anti_windup
            )
        if self.anti_windup == "back_calculation" and not self.anti_windup_time >= self.ts:
            # Forward Euler of u2' = (v_sat - v) / Tt overshoots the limit for Tt < Ts.
            raise ParamError("anti_windup_time", f"a number >= ts = {self.ts} (s)", self.anti_windup_time)
    integrator: bool = True  # False: u2 stays 0 (ablation); a default, so older callers build alike

    @classmethod
    def from_table(cls, table: Mapping[str, Any], ts: float, model: NominalModel) -> AnneftcsParams:
        """Build from a ``[controller.anneftcs]`` table; raises ``ParamError`` naming the key."""
        v = read_table(table, _FIELDS)
        if not ts > 0.0:
            raise ParamError("ts", "a number > 0", ts)
        try:
            rbf = RbfLayout.evenly_spaced(v["z_min"], v["z_max"], v["centres"], v["sigma"])
        except ValueError as exc:
            raise ParamError("z_max", "a list of 3 numbers, each above z_min", v["z_max"]) from exc
        return cls(
            ts=ts,
            model=model,
            c1=v["c1"],
            c2=v["c2"],
            k=v["k"],
            learning_rate=v["learning_rate"],
            delta=v["delta"],
            sign=v["sign"],
            rbf=rbf,
            seed=v["seed"],
            weight_init_max=v["weight_init_max"],
            weight_bound=v["weight_bound"],
            u_max=v["u_max"],
            leakage=v["leakage"],
            leakage_gain=v["leakage_gain"],
            anti_windup=v["anti_windup"],
            anti_windup_time=v["anti_windup_time"],
            integrator=v["integrator"],
        )


class AnneftcsState(NamedTuple):
    """Everything that carries over from one sample to the next. Immutable: copy freely.

    (A named tuple rather than a frozen dataclass: it is built once per step and costs a
    quarter as much.)
    """

    weights: tuple[float, ...]
    u2: float
    d_hat: float
    prev_x1: float | None
    prev_x2: float | None


class Anneftcs:
    """The ANNEFTCS controller: call ``step(x1, x2)`` once per sample period Ts."""

    def __init__(self, params: AnneftcsParams):
        self.params = params
        self._sgn = SIGN_FUNCTIONS[params.sign]
        # Per-step leak factors, worked out once: Ts (1/gamma) sigma for sigma-modification,
        # Ts (1/gamma) nu (times |s| each step) for e-modification; None for the paper's law.
        leak_rate = params.ts * params.learning_rate * params.leakage_gain
        self._sigma_keep: float | None = None
        self._e_rate: float | None = None
        if params.leakage == "sigma":
            self._sigma_keep = 1.0 - leak_rate  # in (0, 1): checked in AnneftcsParams
        elif params.leakage == "e":
            self._e_rate = leak_rate
        self._aw_conditional = params.anti_windup == "conditional"
        self._aw_back_gain: float | None = (
            1.0 / params.anti_windup_time if params.anti_windup == "back_calculation" else None
        )
        self.reset()

    def reset(self) -> None:
        """Back to the initial state: seeded initial weights, zero integrator, no history."""
        p = self.params
        self._state = AnneftcsState(
            weights=initial_weights(p.rbf.size, p.seed, p.weight_init_max),
            u2=0.0,
            d_hat=0.0,
            prev_x1=None,
            prev_x2=None,
        )
        self.diagnostics = Diagnostics()

    @property
    def state(self) -> AnneftcsState:
        return self._state

    @state.setter
    def state(self, value: AnneftcsState) -> None:
        if len(value.weights) != self.params.rbf.size:
            raise ValueError(
                f"state has {len(value.weights)} weights, controller has {self.params.rbf.size} centres"
            )
        self._state = value

    def restart_history(self) -> None:
        """Forget the previous sample (the next one is not consecutive); keep what was learnt."""
        self._state = self._state._replace(prev_x1=None, prev_x2=None)

    def step(self, x1: float, x2: float, adapt: bool = True, periods: int = 1) -> float:
        """One sample period: return the command u(k) for the sampled state.

        With ``adapt=False`` the command is computed but neither W nor u2 is updated
        (the safe state freezes learning on data it does not trust). ``periods`` is the
        number of plant periods since the previous sample (1: consecutive; 2 after one
        lost sample): the differences are taken over ``periods * Ts``. ``periods = 1``
        computes exactly what it always did, to the bit.
        """
        p = self.params
        st = self._state
        ts = p.ts
        # Differences span the time between the two samples. The integrators (u2, W) do not:
        # they advance one controller period per step, as in every other step. Over the gap
        # the controller did not step and the plant held the previous command, whose u2 was
        # already decided; integrating n Ts now would extrapolate this sample's s and phi
        # back over periods the controller never saw, and change u by up to n times a usual
        # step at once (a jump the plant's du check exists to refuse).
        span = ts
        if periods != 1:
            if periods < 1:
                raise ValueError(f"periods = {periods}: expected a whole number >= 1")
            span = ts * periods
        z = (x1, x2, st.d_hat)
        phi = p.rbf.basis(z)
        weights = st.weights
        fhat = 0.0
        for w, ph in zip(weights, phi):
            fhat += w * ph

        if st.prev_x1 is None or st.prev_x2 is None:
            d_hat = st.d_hat
            s = p.c1 * d_hat + st.u2
        else:
            dx1 = (x1 - st.prev_x1) / span
            dx2 = (x2 - st.prev_x2) / span
            d_hat = dx1 - 0.5 * (x2 + st.prev_x2)
            s = p.c1 * dx1 + dx2 + fhat + p.c2 * x1

        # The nominal G and Q, guarded inline (a helper call would cost some 3 % of a step;
        # ismc.py has the same lines): any failure is a ModelError, raised before the state
        # changes. try costs nothing unless something raises.
        model = p.model
        try:
            g = model.G(x1, x2)
        except Exception as exc:
            raise ModelError.raised(model, "G", x1, x2, exc) from exc
        try:
            q = model.Q(x1, x2)
        except Exception as exc:
            raise ModelError.raised(model, "Q", x1, x2, exc) from exc
        try:
            # One test: g * 0 and q * 0 are both zero exactly when g and q are finite (inf * 0
            # and nan * 0 are nan), and then 0 != q exactly when q is not zero.
            usable = g * 0.0 == q * 0.0 != q
        except TypeError:  # g or q is not a number
            usable = False
        if not usable:
            raise ModelError.unusable(model, x1, x2, g, q)
        u1 = -g - p.c1 * x2 - fhat - p.c2 * x1
        v = u1 + st.u2
        u = v / q
        saturated = False
        if p.u_max is not None and abs(u) > p.u_max:
            u = math.copysign(p.u_max, u)
            saturated = True

        if adapt:
            gain = ts * p.learning_rate * s
            if self._sigma_keep is not None:  # sigma-modification: W' = (1/gamma)(s phi - sigma W)
                keep = self._sigma_keep
                new_w = [keep * w + gain * ph for w, ph in zip(weights, phi)]
            elif self._e_rate is not None:  # e-modification: W' = (1/gamma)(s phi - nu |s| W)
                keep = max(0.0, 1.0 - self._e_rate * abs(s))
                new_w = [keep * w + gain * ph for w, ph in zip(weights, phi)]
            else:  # the paper's (A6)
                new_w = [w + gain * ph for w, ph in zip(weights, phi)]
            if p.weight_bound is not None:
                # Added in order, as firmware does (and CPython 3.11's sum): from 3.12 on sum()
                # of floats is compensated, so its last bits would depend on the interpreter.
                sq = 0.0
                for w in new_w:
                    sq += w * w
                norm = math.sqrt(sq)
                if norm > p.weight_bound:
                    factor = p.weight_bound / norm
                    new_w = [w * factor for w in new_w]
            du2 = -p.c1 * fhat - p.k * self._sgn(s, p.delta)
            if saturated:
                # v - q u is how far the unsaturated command lies beyond what the plant gets.
                if self._aw_conditional:
                    if du2 * (v - q * u) > 0.0:  # integrating would wind further into the limit
                        du2 = 0.0
                elif self._aw_back_gain is not None:
                    du2 += (q * u - v) * self._aw_back_gain
            u2_next = st.u2 + ts * du2 if p.integrator else 0.0
            self._state = AnneftcsState(tuple(new_w), u2_next, d_hat, x1, x2)
        else:
            self._state = AnneftcsState(weights, st.u2, d_hat, x1, x2)

        self.diagnostics = Diagnostics(s, fhat, d_hat, u1, st.u2, u, saturated)
        return u
