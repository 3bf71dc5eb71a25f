"""Plant realism: a true plant that is not the controller's model, a sensor, an actuator.

A scenario's ``[plant.realism]`` table makes the plant less ideal than the nominal model
the controller carries, so that a test shows what robustness is left:

* the **true plant** differs from the nominal model: another ``model`` and/or its G and Q
  scaled (``g_scale``, ``input_gain``);
* the **actuator** limits the command before the plant integrates it: rate limit
  (``du_limit``, per second) then saturation (``u_limit``);
* the **sensor** corrupts the state the controller receives: seeded Gaussian noise
  (``noise_std``, ``noise_std_x1``, ``noise_std_x2``, ``seed``) then a transport
  delay of whole samples (``delay``).

The parameters are a frozen ``Realism``; what they remember between samples is an
explicit ``RealismState``. As a discrete system in the manner of Simulink or Drake, per
sample k: ``output(state, x_k)`` (pure) is the measurement y_k the controller gets, and
``step(state, x_k, u_k)`` gives the command the plant integrates over [t_k, t_k+1) and
the state of sample k+1. ``RealisticPlant`` wraps a ``PlantSimulator`` with both, and
``hil.sim.simulate.build_plant`` is the one function that makes the plant of ``hil sim`` and of the plant
emulator (``hil plant``, ``hil run``), so the two cannot differ.

Without the table (``Realism()``) nothing is added, drawn or rounded: the plant is the
nominal one and runs bit for bit as it always did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from firmware_model import NominalModel
from hil.sim.plant import PlantSimulator, scaled_model


@dataclass(frozen=True)
class Realism:
    """How the true plant, its actuator and its sensor differ from the ideal; default: not at all."""

    model_spec: str = ""  # "" : the true plant is the scenario's nominal [plant] model
    model: NominalModel | None = None  # the resolved ``model_spec`` (None: the nominal one)
    input_gain: float = 1.0  # true Q = input_gain * Q (0.8: the actuator is 20 % weaker)
    g_scale: float = 1.0  # true G = g_scale * G
    noise_std_x1: float = 0.0  # std of the Gaussian noise added to the measured x1
    noise_std_x2: float = 0.0  # ... and to x2
    seed: int = 0  # numpy default_rng(seed): the same noise, sample for sample, wherever it runs
    delay: int = 0  # whole samples between sensing and the controller receiving it
    u_limit: float | None = None  # |u| the actuator can deliver
    du_limit: float | None = None  # |du/dt| the actuator can slew, per second

    def __post_init__(self) -> None:
        if self.delay < 0:
            raise ValueError(f"delay must be >= 0 samples, got {self.delay}")
        for name in ("noise_std_x1", "noise_std_x2"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("u_limit", "du_limit"):
            value = getattr(self, name)
            if value is not None and value <= 0.0:
                raise ValueError(f"{name} must be > 0, got {value}")

    @property
    def perturbed(self) -> bool:
        """Whether the true plant differs from the nominal model."""
        return self.model is not None or self.input_gain != 1.0 or self.g_scale != 1.0

    @property
    def noisy(self) -> bool:
        return self.noise_std_x1 > 0.0 or self.noise_std_x2 > 0.0

    @property
    def limited(self) -> bool:
        return self.u_limit is not None or self.du_limit is not None

    @property
    def active(self) -> bool:
        """Whether anything differs from the ideal plant (else every call is the identity)."""
        return self.perturbed or self.noisy or self.limited or self.delay > 0

    def describe(self) -> str:
        """One line for labels and logs, e.g. ``Q x0.8, noise 0.001/0.001 (seed 3), delay 1``."""
        parts = []
        if self.model is not None:
            parts.append(f"true model {self.model_spec}")
        if self.g_scale != 1.0:
            parts.append(f"G x{self.g_scale:g}")
        if self.input_gain != 1.0:
            parts.append(f"Q x{self.input_gain:g}")
        if self.noisy:
            parts.append(f"noise {self.noise_std_x1:g}/{self.noise_std_x2:g} (seed {self.seed})")
        if self.delay:
            parts.append(f"delay {self.delay}")
        if self.du_limit is not None:
            parts.append(f"|du/dt| <= {self.du_limit:g}/s")
        if self.u_limit is not None:
            parts.append(f"|u| <= {self.u_limit:g}")
        return ", ".join(parts) if parts else "ideal plant"

    # -- the true plant -------------------------------------------------------------------

    def true_model(self, nominal: NominalModel) -> NominalModel:
        """The model the plant integrates: ``nominal`` itself when nothing perturbs it.

        The nominal object is returned unchanged (not a wrapper), so an ideal plant makes
        the very same calls, and so the same bits, as before realism existed.
        """
        if not self.perturbed:
            return nominal
        base = self.model if self.model is not None else nominal
        if self.g_scale == 1.0 and self.input_gain == 1.0:
            return base
        return scaled_model(base, self.g_scale, self.input_gain)

    # -- the discrete part: state, output, step ------------------------------------------

    def initial_state(self, x0: tuple[float, float], ts: float) -> RealismState:
        """The state at sample 0 of a plant sampled every ``ts``: actuator at rest (u = 0),
        the delay line full of x0.

        Before t = 0 the sensor has nothing else to report than the initial state, so the
        first ``delay`` measurements the controller gets are x0, exactly (without noise).
        """
        rng = np.random.default_rng(self.seed) if self.noisy else None
        x0 = (float(x0[0]), float(x0[1]))
        return RealismState(
            k=0,
            u_prev=0.0,
            noise=self._draw(rng),
            pending=(x0,) * self.delay,
            rng=rng,
            ts=ts,
        )

    def sensed(self, state: RealismState, x1: float, x2: float) -> tuple[float, float]:
        """The sensor's reading of the true state at sample ``state.k``: true + noise, no delay."""
        n1, n2 = state.noise
        return (x1 + n1 if self.noise_std_x1 > 0.0 else x1, x2 + n2 if self.noise_std_x2 > 0.0 else x2)

    def output(self, state: RealismState, x1: float, x2: float) -> tuple[float, float]:
        """The measurement the controller receives at sample k (true state ``x1, x2`` at k).

        Pure: calling it again (a re-sent frame) gives the same values. Noise is added at
        the sensor, before the delay, as on a real sensor and link: the delayed series is
        the undelayed one shifted by ``delay`` samples, noise included.
        """
        if self.delay:
            return state.pending[0]
        return self.sensed(state, x1, x2)

    def actuate(self, state: RealismState, u: float) -> float:
        """The command the plant integrates when ``u`` is asked for: rate limit, then saturation.

        The rate limit acts on the actuator's position (the previous applied command), which
        saturation keeps within ``u_limit``; saturating last guarantees |u| <= u_limit
        exactly whatever the slew did, and the limiter never winds up beyond the travel.
        """
        if self.du_limit is not None:
            step = self.du_limit * state.ts  # per second -> per sample
            u = min(max(u, state.u_prev - step), state.u_prev + step)
        if self.u_limit is not None:
            u = min(max(u, -self.u_limit), self.u_limit)
        return u

    def step(self, state: RealismState, x1: float, x2: float, u: float) -> tuple[RealismState, float]:
        """One sample: (the state of sample k+1, the command applied over [t_k, t_k+1)).

        ``x1, x2`` is the true state at sample k, ``u`` the command that answers it. The
        noise generator is shared with (and advanced for) the state passed in, which is
        thereby used up: ``copy()`` it first to branch a run.
        """
        applied = self.actuate(state, u)
        pending = state.pending
        if self.delay:
            pending = (*pending[1:], self.sensed(state, x1, x2))
        return replace(
            state, k=state.k + 1, u_prev=applied, noise=self._draw(state.rng), pending=pending
        ), applied

    def _draw(self, rng: np.random.Generator | None) -> tuple[float, float]:
        """The noise of one sample: two standard normals, always both (so x1's noise does
        not depend on whether x2 is noisy), scaled by each channel's std."""
        if rng is None:
            return (0.0, 0.0)
        z1, z2 = rng.standard_normal(2)
        return (self.noise_std_x1 * float(z1), self.noise_std_x2 * float(z2))


@dataclass(frozen=True)
class RealismState:
    """What realism remembers between samples; ``copy()`` gives an independent snapshot."""

    k: int  # the sample this state belongs to
    u_prev: float  # the actuator's position: the command applied over the previous period
    noise: tuple[float, float]  # the sensor noise of sample k (drawn when the state was made)
    pending: tuple[tuple[float, float], ...]  # sensed values in transit, oldest first (``delay``)
    rng: np.random.Generator | None = field(compare=False)  # None: no noise
    ts: float  # the sample period, for the rate limit (per second -> per sample)

    def copy(self) -> RealismState:
        """The same state with its own noise generator (the rest is immutable)."""
        if self.rng is None:
            return self
        rng = np.random.Generator(type(self.rng.bit_generator)())
        rng.bit_generator.state = self.rng.bit_generator.state
        return replace(self, rng=rng)


class RealisticPlant:
    """A ``PlantSimulator`` seen through its actuator and sensor: what a controller is connected to.

    ``x1``, ``x2`` and ``fault_now()`` are the true plant's (what criteria judge, what the
    fault-truth frame carries); ``measured()`` is what the controller is sent; ``advance(u)``
    takes the commanded u and integrates the actuator's ``u_applied``.
    """

    def __init__(self, sim: PlantSimulator, realism: Realism):
        self.sim = sim
        self.realism = realism
        self.reset()

    def reset(self) -> None:
        self.sim.reset()
        self.state = self.realism.initial_state(self.sim.x0, self.sim.ts)
        self.u_applied = math.nan  # the command applied over the last period (nan: none yet)

    # The true plant, as PlantSimulator has it.
    @property
    def x1(self) -> float:
        return self.sim.x1

    @property
    def x2(self) -> float:
        return self.sim.x2

    @property
    def k(self) -> int:
        return self.sim.k

    @property
    def t(self) -> float:
        return self.sim.t

    @property
    def ts(self) -> float:
        return self.sim.ts

    @property
    def x0(self) -> tuple[float, float]:
        return self.sim.x0

    def fault_now(self) -> float:
        return self.sim.fault_now()

    def measured(self) -> tuple[float, float]:
        """The state the controller receives at this sample (noisy, delayed)."""
        if not self.realism.active:
            return self.sim.x1, self.sim.x2
        return self.realism.output(self.state, self.sim.x1, self.sim.x2)

    def advance(self, u: float) -> None:
        """Integrate to the next sample with the command ``u`` through the actuator.

        The realism state moves on only once the plant did, so a plant that raised (model
        error, divergence) is left at the sample it failed on, as ``PlantSimulator`` is.
        """
        if not self.realism.active:
            self.sim.advance(u)
            self.u_applied = u
            return
        state, applied = self.realism.step(self.state, self.sim.x1, self.sim.x2, u)
        self.sim.advance(applied)
        self.state, self.u_applied = state, applied
