"""The compiled firmware core from Python, through ctypes, with firmware_model's interface.

``CAnneftcs`` and ``CIsmc`` step, save and restore like ``firmware_model.Anneftcs`` and
``Ismc`` (``step``, ``state``, ``diagnostics``, ``restart_history``, ``reset``; ``step``
raises ``ModelError`` where the C step returns a model error), so anything that drives a
firmware_model controller drives the C one: ``hil.sim.simulate`` through a scenario whose
``build_controller`` returns one (tests/test_firmware_c.py does this).

    core = Core(build_shared(tmp_dir))
    ctrl = CAnneftcs(core, params)                # firmware_model.AnneftcsParams
    ctrl = CAnneftcs.from_scenario(core, "paper_sec5_2")  # generated/params.h's table
    u = ctrl.step(x1, x2)

The ctypes structs mirror firmware/core/fw_core.h; ``Core`` refuses a library whose
FW_MAX_CENTRES or struct sizes differ from them.
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from firmware.gen_params import MODELS, U64, Enum, anneftcs_values, ismc_values
from firmware_model import AnneftcsParams, AnneftcsState, Diagnostics, IsmcParams, IsmcState, ModelError

c_double, c_int32, c_int, c_size_t = ctypes.c_double, ctypes.c_int32, ctypes.c_int, ctypes.c_size_t

# fw_status
FW_OK = 0
FW_ERR_G_NOT_FINITE = 1
FW_ERR_Q_NOT_FINITE = 2
FW_ERR_Q_ZERO = 3
FW_ERR_PERIODS = 4
FW_ERR_PARAMS = 5
#: The ModelError each model status stands for: (function, cause).
MODEL_ERRORS = {
    FW_ERR_G_NOT_FINITE: ("G", "is not a finite number: the drift must be a finite number (firmware)"),
    FW_ERR_Q_NOT_FINITE: ("Q", "is not a finite number: the input gain must be a finite number (firmware)"),
    FW_ERR_Q_ZERO: ("Q", "= 0.0: the input gain must be non-zero (firmware)"),
}
MODEL_NAMES = {e.value: name for name, e in MODELS.items()}


class Diag(ctypes.Structure):
    _fields_ = [
        ("s", c_double), ("fhat", c_double), ("fault_estimate", c_double), ("u1", c_double),
        ("u2", c_double), ("u", c_double), ("saturated", c_int32),
    ]  # fmt: skip

    def to_python(self) -> Diagnostics:
        return Diagnostics(self.s, self.fhat, self.fault_estimate, self.u1, self.u2, self.u, bool(self.saturated))


class Input(ctypes.Structure):
    _fields_ = [
        ("x1", c_double), ("x2", c_double), ("adapt", c_int32), ("periods", c_int32), ("restart", c_int32),
        ("reset", c_int32),
    ]  # fmt: skip


class Output(ctypes.Structure):
    _fields_ = [("status", c_int32), ("u", c_double), ("diag", Diag)]


class IsmcParamsC(ctypes.Structure):
    _fields_ = [
        ("ts", c_double), ("model", c_int32), ("c1", c_double), ("c2", c_double), ("k", c_double),
        ("sign", c_int32), ("delta", c_double), ("has_u_max", c_int32), ("u_max", c_double),
    ]  # fmt: skip


class IsmcStateC(ctypes.Structure):
    _fields_ = [("integral_x1", c_double)]


def _anneftcs_structs(m: int) -> tuple[type[ctypes.Structure], type[ctypes.Structure], type[ctypes.Structure]]:
    """fw_rbf_layout, fw_anneftcs_params and fw_anneftcs_state for FW_MAX_CENTRES = m."""

    class RbfLayoutC(ctypes.Structure):
        _fields_ = [
            ("z_min", c_double * 3), ("z_max", c_double * 3), ("n_centres", c_int32),
            ("centres", (c_double * 3) * m), ("inv_sigma2", c_double * m),
        ]  # fmt: skip

    class AnneftcsParamsC(ctypes.Structure):
        _fields_ = [
            ("ts", c_double), ("model", c_int32), ("c1", c_double), ("c2", c_double), ("k", c_double),
            ("learning_rate", c_double), ("delta", c_double), ("sign", c_int32), ("rbf", RbfLayoutC),
            ("seed", ctypes.c_uint64), ("weight_init_max", c_double),
            ("has_weight_bound", c_int32), ("weight_bound", c_double),
            ("has_u_max", c_int32), ("u_max", c_double),
            ("leakage", c_int32), ("leakage_gain", c_double),
            ("anti_windup", c_int32), ("anti_windup_time", c_double),
            ("integrator", c_int32), ("initial_weights", c_double * m),
        ]  # fmt: skip

    class AnneftcsStateC(ctypes.Structure):
        _fields_ = [
            ("weights", c_double * m), ("u2", c_double), ("d_hat", c_double),
            ("prev_x1", c_double), ("prev_x2", c_double), ("has_prev", c_int32),
        ]  # fmt: skip

    return RbfLayoutC, AnneftcsParamsC, AnneftcsStateC


def fill(struct: ctypes.Structure, values: Mapping[str, Any]) -> ctypes.Structure:
    """Set ``struct``'s fields from gen_params' values (the header's source), in place."""
    for key, v in values.items():
        if isinstance(v, Enum | U64):
            setattr(struct, key, v.value)
        elif isinstance(v, Mapping):
            fill(getattr(struct, key), v)
        elif isinstance(v, list):
            arr = getattr(struct, key)
            for i, item in enumerate(v):
                if isinstance(item, list):
                    for j, x in enumerate(item):
                        arr[i][j] = x
                else:
                    arr[i] = item
        else:
            setattr(struct, key, v)
    return struct


class Core:
    """libfwcore.so, loaded, its layout checked against the structs here."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        lib = ctypes.CDLL(str(path))
        self.lib = lib
        lib.fw_max_centres.restype = c_int32
        self.max_centres = lib.fw_max_centres()
        self.RbfLayout, self.AnneftcsParams, self.AnneftcsState = _anneftcs_structs(self.max_centres)

        class Scenario(ctypes.Structure):
            _fields_ = [
                ("name", ctypes.c_char_p), ("controller", c_int32),
                ("anneftcs", ctypes.POINTER(self.AnneftcsParams)), ("ismc", ctypes.POINTER(IsmcParamsC)),
            ]  # fmt: skip

        self.Scenario = Scenario
        lib.fw_struct_size.restype = c_size_t
        lib.fw_struct_size.argtypes = [c_int32]
        mine = [self.AnneftcsParams, self.AnneftcsState, IsmcParamsC, IsmcStateC, Diag, Input, Output, Scenario]
        for which, struct in enumerate(mine):
            theirs = lib.fw_struct_size(which)
            if theirs != ctypes.sizeof(struct):
                raise RuntimeError(
                    f"{path}: struct {struct.__name__} is {theirs} bytes in the library, "
                    f"{ctypes.sizeof(struct)} here: firmware/binding.py no longer mirrors fw_core.h"
                )
        P, S = ctypes.POINTER, self.AnneftcsState
        self._sig("fw_anneftcs_step", c_int, [P(self.AnneftcsParams), P(S), c_double, c_double, c_int, c_int,
                                              P(c_double), P(Diag)])  # fmt: skip
        self._sig("fw_anneftcs_reset", None, [P(self.AnneftcsParams), P(S)])
        self._sig("fw_anneftcs_restart_history", None, [P(S)])
        self._sig("fw_anneftcs_check_params", c_int, [P(self.AnneftcsParams)])
        self._sig("fw_anneftcs_run", None, [P(self.AnneftcsParams), P(S), c_size_t, P(Input), P(Output), P(S)])
        self._sig("fw_ismc_step", c_int, [P(IsmcParamsC), P(IsmcStateC), c_double, c_double, c_int, c_int,
                                          P(c_double), P(Diag)])  # fmt: skip
        self._sig("fw_ismc_reset", None, [P(IsmcParamsC), P(IsmcStateC)])
        self._sig("fw_ismc_restart_history", None, [P(IsmcStateC)])
        self._sig("fw_ismc_check_params", c_int, [P(IsmcParamsC)])
        self._sig("fw_ismc_run", None, [P(IsmcParamsC), P(IsmcStateC), c_size_t, P(Input), P(Output), P(IsmcStateC)])
        self._sig("fw_model_eval", c_int, [c_int32, c_double, c_double, P(c_double), P(c_double)])
        self._sig("fw_model_check", c_int, [c_double, c_double])
        self._sig("fw_scenario_count", c_size_t, [])
        self._sig("fw_scenario_at", P(Scenario), [c_size_t])
        self._sig("fw_scenario_find", P(Scenario), [ctypes.c_char_p])

    def _sig(self, name: str, restype: Any, argtypes: list[Any]) -> None:
        fn = getattr(self.lib, name)
        fn.restype = restype
        fn.argtypes = argtypes

    def anneftcs_params(self, params: AnneftcsParams) -> ctypes.Structure:
        """firmware_model's params as the firmware's struct (what gen_params writes into the header)."""
        if params.rbf.size > self.max_centres:
            raise ValueError(f"{params.rbf.size} centres: this build has FW_MAX_CENTRES = {self.max_centres}")
        return fill(self.AnneftcsParams(), anneftcs_values(params))

    def ismc_params(self, params: IsmcParams) -> IsmcParamsC:
        return fill(IsmcParamsC(), ismc_values(params))

    def scenario(self, name: str) -> Any:
        """The generated table's entry for ``name`` (fw_scenario_find); KeyError if it has none."""
        ptr = self.lib.fw_scenario_find(name.encode())
        if not ptr:
            raise KeyError(f"no scenario {name!r} in firmware/generated/params.h")
        return ptr.contents

    def scenario_names(self) -> list[str]:
        return [self.lib.fw_scenario_at(i).contents.name.decode() for i in range(self.lib.fw_scenario_count())]


def _raise_for(status: int, model: int, x1: float, x2: float) -> None:
    if status in MODEL_ERRORS:
        function, cause = MODEL_ERRORS[status]
        raise ModelError(MODEL_NAMES.get(model, str(model)), function, x1, x2, cause)
    if status == FW_ERR_PERIODS:
        raise ValueError("periods: expected a whole number >= 1")
    raise RuntimeError(f"firmware step returned status {status}")


def _copy(struct: ctypes.Structure) -> ctypes.Structure:
    out = type(struct)()
    ctypes.memmove(ctypes.byref(out), ctypes.byref(struct), ctypes.sizeof(struct))
    return out


def _run(fn: Any, args: tuple[Any, Any], state_type: Any, *columns: Any) -> tuple[Any, Any]:
    import numpy as np  # only here: stepping needs no numpy

    n = len(columns[0])
    if any(len(c) != n for c in columns):
        raise ValueError("x1, x2, adapt, periods, restart and reset must have one entry per step")
    inputs = np.zeros(n, dtype=np.dtype(Input))
    for name, col in zip(("x1", "x2", "adapt", "periods", "restart", "reset"), columns):
        inputs[name] = col
    out = np.zeros(n, dtype=np.dtype(Output))
    states = np.zeros(n, dtype=np.dtype(state_type))
    P = ctypes.POINTER
    fn(*args, n, inputs.ctypes.data_as(P(Input)), out.ctypes.data_as(P(Output)), states.ctypes.data_as(P(state_type)))
    return out, states


class _CController:
    """What both C controllers share: one foreign call per step, the state as raw bytes."""

    _prefix = ""  # fw_<prefix>_step and the rest

    def __init__(self, core: Core, c_params: ctypes.Structure, state_type: Any):
        self.core = core
        check = getattr(core.lib, f"fw_{self._prefix}_check_params")
        if check(ctypes.byref(c_params)) != FW_OK:
            raise ValueError(f"the firmware refuses these parameters (fw_{self._prefix}_check_params)")
        self.c_params = c_params
        self._state_type = state_type
        self._state = state_type()
        self._diag = Diag()
        self._u = c_double()
        # byref objects made once: a step is one foreign call, no allocation of them.
        self._args = (ctypes.byref(c_params), ctypes.byref(self._state))
        self._out = (ctypes.byref(self._u), ctypes.byref(self._diag))
        self._step = getattr(core.lib, f"fw_{self._prefix}_step")
        self.reset()

    def reset(self) -> None:
        """Back to the initial state (fw_*_reset); diagnostics zero."""
        getattr(self.core.lib, f"fw_{self._prefix}_reset")(*self._args)
        self.diagnostics = Diagnostics()

    def restart_history(self) -> None:
        """The next sample is not consecutive (fw_*_restart_history)."""
        getattr(self.core.lib, f"fw_{self._prefix}_restart_history")(self._args[1])

    def step(self, x1: float, x2: float, adapt: bool = True, periods: int = 1) -> float:
        """One sample period, as firmware_model's ``step``: ``ModelError`` on a model error (the
        state and ``diagnostics`` left as they were), ``ValueError`` for periods < 1."""
        status = self._step(*self._args, x1, x2, 1 if adapt else 0, periods, *self._out)
        if status != FW_OK:
            _raise_for(status, self.c_params.model, x1, x2)
        self.diagnostics = self._diag.to_python()
        return self._u.value

    def run(
        self, x1: Any, x2: Any, adapt: Any, periods: Any, restart: Any, reset: Any = None
    ) -> tuple[Any, Any]:
        """Steps with these inputs (equal-length sequences) in one foreign call (fw_*_run):
        ``reset[i]`` resets the controller and ``restart[i]`` restarts its history before step
        i. Returns numpy structured arrays of the outputs (status, u, diag) and of the state
        after each step; the controller ends in the last one. ``diagnostics`` is left as it was."""
        fn = getattr(self.core.lib, f"fw_{self._prefix}_run")
        reset = [0] * len(x1) if reset is None else reset
        return _run(fn, self._args, self._state_type, x1, x2, adapt, periods, restart, reset)

    @property
    def raw_state(self) -> bytes:
        """The C state's bytes: the firmware's save (a struct copy)."""
        return ctypes.string_at(ctypes.byref(self._state), ctypes.sizeof(self._state))

    @raw_state.setter
    def raw_state(self, value: bytes) -> None:
        if len(value) != ctypes.sizeof(self._state):
            raise ValueError(f"a state is {ctypes.sizeof(self._state)} bytes, got {len(value)}")
        ctypes.memmove(ctypes.byref(self._state), value, len(value))


class CAnneftcs(_CController):
    """The C ANNEFTCS with ``firmware_model.Anneftcs``'s interface."""

    _prefix = "anneftcs"

    def __init__(self, core: Core, params: AnneftcsParams | ctypes.Structure):
        c_params = core.anneftcs_params(params) if isinstance(params, AnneftcsParams) else _copy(params)
        self.n_centres = c_params.rbf.n_centres
        super().__init__(core, c_params, core.AnneftcsState)

    @classmethod
    def from_scenario(cls, core: Core, name: str) -> CAnneftcs:
        """The generated header's parameters of scenario ``name``, as the firmware carries them."""
        entry = core.scenario(name)
        if not entry.anneftcs:
            raise KeyError(f"scenario {name!r} has no [controller.anneftcs] in the header")
        return cls(core, entry.anneftcs.contents)

    @property
    def state(self) -> AnneftcsState:
        """firmware_model's immutable state (prev_x1/prev_x2 None without a previous sample)."""
        st = self._state
        prev = (st.prev_x1, st.prev_x2) if st.has_prev else (None, None)
        return AnneftcsState(tuple(st.weights[: self.n_centres]), st.u2, st.d_hat, *prev)

    @state.setter
    def state(self, value: AnneftcsState) -> None:
        if len(value.weights) != self.n_centres:
            raise ValueError(f"state has {len(value.weights)} weights, controller has {self.n_centres} centres")
        st = self.core.AnneftcsState()  # zeros: the C state's bytes of "no previous sample" too
        for i, w in enumerate(value.weights):
            st.weights[i] = w
        st.u2, st.d_hat = value.u2, value.d_hat
        if value.prev_x1 is not None and value.prev_x2 is not None:
            st.prev_x1, st.prev_x2, st.has_prev = value.prev_x1, value.prev_x2, 1
        ctypes.memmove(ctypes.byref(self._state), ctypes.byref(st), ctypes.sizeof(st))


class CIsmc(_CController):
    """The C ISMC baseline with ``firmware_model.Ismc``'s interface."""

    _prefix = "ismc"

    def __init__(self, core: Core, params: IsmcParams | IsmcParamsC):
        c_params = core.ismc_params(params) if isinstance(params, IsmcParams) else _copy(params)
        super().__init__(core, c_params, IsmcStateC)

    @classmethod
    def from_scenario(cls, core: Core, name: str) -> CIsmc:
        """The generated header's parameters of scenario ``name``, as the firmware carries them."""
        entry = core.scenario(name)
        if not entry.ismc:
            raise KeyError(f"scenario {name!r} has no [controller.ismc] in the header")
        return cls(core, entry.ismc.contents)

    @property
    def state(self) -> IsmcState:
        return IsmcState(self._state.integral_x1)

    @state.setter
    def state(self, value: IsmcState) -> None:
        self._state.integral_x1 = value.integral_x1
