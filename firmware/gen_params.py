"""Generate ``firmware/generated/params.h`` from firmware_model's own tables.

Every built-in scenario (``hil/configs/*.toml``) is loaded with hil's loader and each of its
controller tables is built into ``AnneftcsParams`` / ``IsmcParams`` exactly as
``Scenario.build_controller`` builds them; the header then holds those objects' numbers as C99
hexadecimal floating-point literals, which carry the exact bits. Nothing is typed twice: the
RBF centres, the 1/sigma^2 and the seeded initial weights are the ones firmware_model worked
out, so the firmware and the Python model start from the same bits.

    python -m firmware.gen_params            # write the headers
    python -m firmware.gen_params --check    # exit 1 if a committed header is stale

It also writes ``firmware/generated/node_params.h``: what the firmware node (``firmware/node``)
takes from each scenario, its receiver's counter rules and ``[hil.plausibility]`` limits and its
watchdog, computed by the very functions that configure hil's own controller node
(``hil.links.open.receive_settings``, ``hil.nodes.runner.controller_options``), one table for
real time and one for lockstep: the firmware refuses and recovers as hil's controller does.

The output depends on nothing but the scenarios and firmware_model (no date, no path of this
machine), so it is the same on every run and every checkout.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware_model import BUILTIN_MODELS, AnneftcsParams, IsmcParams
from firmware_model.rbf import initial_weights
from hil.scenario.config import Scenario, builtin_scenarios, load_scenario

HERE = Path(__file__).resolve().parent
HEADER = HERE / "generated" / "params.h"
#: How the header is named in messages: relative to the checkout, as a reviewer finds it.
HEADER_NAME = "firmware/generated/params.h"
NODE_HEADER = HERE / "generated" / "node_params.h"
NODE_HEADER_NAME = "firmware/generated/node_params.h"
COMMAND = "python -m firmware.gen_params"


class GenError(ValueError):
    """A scenario the firmware cannot carry (a user model, a seed beyond 64 bits)."""


@dataclass(frozen=True)
class Enum:
    """A C enumerator: its name goes into the header, its value into a ctypes struct."""

    name: str
    value: int


@dataclass(frozen=True)
class U64:
    """An unsigned 64-bit integer (the seed): ``UINT64_C(n)`` in the header."""

    value: int


# The enumerators of firmware/core/fw_core.h; tests/test_firmware_c.py checks that a struct
# filled from these values equals, byte for byte, the one the C compiler built from the names.
MODELS = {"system17": Enum("FW_MODEL_SYSTEM17", 17), "system21": Enum("FW_MODEL_SYSTEM21", 21)}
SIGNS = {"smooth": Enum("FW_SIGN_SMOOTH", 0), "true": Enum("FW_SIGN_TRUE", 1)}
LEAKAGES = {"none": Enum("FW_LEAK_NONE", 0), "sigma": Enum("FW_LEAK_SIGMA", 1), "e": Enum("FW_LEAK_E", 2)}
ANTI_WINDUPS = {
    "none": Enum("FW_AW_NONE", 0),
    "conditional": Enum("FW_AW_CONDITIONAL", 1),
    "back_calculation": Enum("FW_AW_BACK_CALCULATION", 2),
}
CONTROLLERS = {"anneftcs": Enum("FW_CONTROLLER_ANNEFTCS", 0), "ismc": Enum("FW_CONTROLLER_ISMC", 1)}


def model_enum(params: AnneftcsParams | IsmcParams, where: str) -> Enum:
    """The firmware's id of the params' nominal model; a user model is refused."""
    model = params.model
    # Identity, not the name: a user's NominalModel may call itself "system21" and compute
    # something else; only firmware_model's own objects have a C twin (fw_model.c).
    if BUILTIN_MODELS.get(model.name) is not model:
        raise GenError(
            f"{where}: the nominal model {model.name!r} is a user model (Python callables G, Q); "
            f"the firmware carries only the built-in models {', '.join(MODELS)}"
        )
    return MODELS[model.name]


def _optional(value: float | None) -> tuple[int, float]:
    """An optional number as the firmware's (has_, value) pair; None is (0, 0.0)."""
    return (0, 0.0) if value is None else (1, value)


def anneftcs_values(params: AnneftcsParams, where: str = "anneftcs") -> dict[str, Any]:
    """The fields of ``fw_anneftcs_params`` (fw_core.h), in its order, from ``params``.

    The one mapping from firmware_model's params to the firmware's: the header is written from
    it and firmware/binding.py fills its ctypes structs from it.
    """
    rbf = params.rbf
    if len(rbf.z_min) != 3:
        raise GenError(f"{where}: the network input has {len(rbf.z_min)} entries; the firmware's has 3")
    if not 0 <= params.seed < 2**64:
        raise GenError(f"{where}: seed {params.seed} does not fit the firmware's 64 bits")
    has_bound, bound = _optional(params.weight_bound)
    has_u_max, u_max = _optional(params.u_max)
    # The state's initial weights as Anneftcs.reset() makes them: the Mersenne Twister stays in
    # Python, the firmware gets its output.
    weights = initial_weights(rbf.size, params.seed, params.weight_init_max)
    return {
        "ts": params.ts,
        "model": model_enum(params, where),
        "c1": params.c1,
        "c2": params.c2,
        "k": params.k,
        "learning_rate": params.learning_rate,
        "delta": params.delta,
        "sign": SIGNS[params.sign],
        "rbf": {
            "z_min": list(rbf.z_min),
            "z_max": list(rbf.z_max),
            "n_centres": rbf.size,
            "centres": [list(c) for c in rbf.centres],
            "inv_sigma2": list(rbf.inv_sigma2),
        },
        "seed": U64(params.seed),
        "weight_init_max": params.weight_init_max,
        "has_weight_bound": has_bound,
        "weight_bound": bound,
        "has_u_max": has_u_max,
        "u_max": u_max,
        "leakage": LEAKAGES[params.leakage],
        "leakage_gain": params.leakage_gain,
        "anti_windup": ANTI_WINDUPS[params.anti_windup],
        "anti_windup_time": params.anti_windup_time,
        "integrator": int(params.integrator),
        "initial_weights": list(weights),
    }


def ismc_values(params: IsmcParams, where: str = "ismc") -> dict[str, Any]:
    """The fields of ``fw_ismc_params`` (fw_core.h), in its order, from ``params``."""
    has_u_max, u_max = _optional(params.u_max)
    return {
        "ts": params.ts,
        "model": model_enum(params, where),
        "c1": params.c1,
        "c2": params.c2,
        "k": params.k,
        "sign": SIGNS[params.sign],
        "delta": params.delta,
        "has_u_max": has_u_max,
        "u_max": u_max,
    }


def c_float(v: float) -> str:
    """A double as a C99 hexadecimal literal: the exact bits (float.hex is C's %a)."""
    # Only finite numbers get here: firmware_model's tables refuse inf and nan.
    return float(v).hex()


def _c_value(v: Any, indent: int) -> str:
    pad = " " * indent
    if isinstance(v, Enum):
        return v.name
    if isinstance(v, U64):
        return f"UINT64_C({v.value})"
    if isinstance(v, bool):  # before int: a bool is an int in Python
        return str(int(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return c_float(v)
    if isinstance(v, Mapping):
        lines = [f"{pad}    .{k} = {_c_value(x, indent + 4)}," for k, x in v.items()]
        return "{\n" + "\n".join(lines) + f"\n{pad}}}"
    if isinstance(v, Sequence):
        if v and isinstance(v[0], Sequence):  # rows of a matrix, one a line
            rows = [f"{pad}    {_c_value(r, indent + 4)}," for r in v]
            return "{\n" + "\n".join(rows) + f"\n{pad}}}"
        items = [_c_value(x, indent) for x in v]
        if len(items) <= 3:
            return "{" + ", ".join(items) + "}"
        lines = [f"{pad}    {', '.join(items[i : i + 3])}," for i in range(0, len(items), 3)]
        return "{\n" + "\n".join(lines) + f"\n{pad}}}"
    raise TypeError(f"no C form for {v!r}")  # pragma: no cover - programming error


def c_ident(name: str) -> str:
    """A scenario name as part of a C identifier (paper_sec5_2 -> paper_sec5_2)."""
    ident = re.sub(r"[^0-9A-Za-z_]", "_", name)
    return ident if ident[:1].isalpha() or ident[:1] == "_" else f"s_{ident}"


@dataclass(frozen=True)
class Entry:
    """One scenario's parameter sets, as the header carries them."""

    name: str
    source: str  # where they came from, for the header's comment
    controller: str
    anneftcs: AnneftcsParams | None
    ismc: IsmcParams | None


def entry(name: str, scenario: Scenario, source: str | None = None) -> Entry:
    """Build a scenario's controllers' params exactly as ``Scenario.build_controller`` does."""
    tables = scenario.controller_tables
    ann = isn = None
    if "anneftcs" in tables:
        ann = AnneftcsParams.from_table(tables["anneftcs"], scenario.ts, scenario.model)
    if "ismc" in tables:
        isn = IsmcParams.from_table(tables["ismc"], scenario.ts, scenario.model)
    return Entry(name, source or f"hil/configs/{name}.toml", scenario.controller, ann, isn)


def builtin_entries() -> list[Entry]:
    """Every built-in scenario, sorted by name (builtin_scenarios sorts), loaded as hil loads it."""
    return [entry(name, load_scenario(path), f"hil/configs/{path.name}") for name, path in builtin_scenarios().items()]


def render(entries: Iterable[Entry]) -> str:
    """The header's text for ``entries`` (raises ``GenError`` for what the firmware cannot carry)."""
    entries = list(entries)
    idents = [c_ident(e.name) for e in entries]
    if len(set(idents)) != len(idents):
        raise GenError(f"scenario names {', '.join(e.name for e in entries)} collide as C identifiers")
    out = [
        f"/* GENERATED by `{COMMAND}` from firmware_model's own tables of the built-in",
        " * scenarios: never edit this file. Change the scenario (hil/configs/NAME.toml) or firmware_model",
        " * and run the generator again; tests/test_firmware_c.py fails while this file is stale.",
        " *",
        " * Every double is a C99 hexadecimal literal, the exact bits firmware_model computes with",
        " * (the decimal in the comment beside some is for the reader only). */",
        "#ifndef FW_GENERATED_PARAMS_H",
        "#define FW_GENERATED_PARAMS_H",
        "",
        '#include "../core/fw_core.h"',
        "",
    ]
    table = []
    for e, ident in zip(entries, idents):
        up = ident.upper()
        out.append(f"/* ---- {e.name} ({e.source}) ---- */")
        out.append("")
        ann_ref = isn_ref = "NULL"
        if e.anneftcs is not None:
            where = f"{e.name}: [controller.anneftcs]"
            values = anneftcs_values(e.anneftcs, where)
            n = values["rbf"]["n_centres"]
            # The static check: a table beyond the build's FW_MAX_CENTRES does not compile, and the
            # error names the scenario and the size it needs.
            out.append(f"FW_STATIC_ASSERT({n} <= FW_MAX_CENTRES, {ident}_anneftcs_needs_FW_MAX_CENTRES_of_{n});")
            out.append(_struct("fw_anneftcs_params", f"FW_{up}_ANNEFTCS", values))
            ann_ref = f"&FW_{up}_ANNEFTCS"
        if e.ismc is not None:
            values = ismc_values(e.ismc, f"{e.name}: [controller.ismc]")
            out.append(_struct("fw_ismc_params", f"FW_{up}_ISMC", values))
            isn_ref = f"&FW_{up}_ISMC"
        table.append(f'    {{"{e.name}", {CONTROLLERS[e.controller].name}, {ann_ref}, {isn_ref}}},')
    out += [
        "/* The scenarios by name: fw_scenario_find(name) (fw_scenarios.c) looks them up. */",
        f"#define FW_SCENARIO_COUNT {len(entries)}",
        "static const fw_scenario FW_SCENARIOS[FW_SCENARIO_COUNT] = {",
        *table,
        "};",
        "",
        "#endif /* FW_GENERATED_PARAMS_H */",
        "",
    ]
    return "\n".join(out)


_DECIMAL_COMMENT = {"ts", "c1", "c2", "k", "learning_rate", "delta", "weight_bound", "u_max", "leakage_gain",
                    "anti_windup_time", "weight_init_max", "max_state_age", "safe_command", "u_min",
                    "silence", "x1_min", "x1_max", "x2_min", "x2_max", "dx1_per_sample",
                    "dx2_per_sample"}  # fmt: skip


def _struct(ctype: str, name: str, values: Mapping[str, Any]) -> str:
    lines = [f"static const {ctype} {name} = {{"]
    for key, v in values.items():
        note = f" /* {v!r} */" if key in _DECIMAL_COMMENT and isinstance(v, float) else ""
        lines.append(f"    .{key} = {_c_value(v, 4)},{note}")
    lines.append("};")
    lines.append("")
    return "\n".join(lines)


def node_values(scenario: Scenario, lockstep: bool, where: str) -> dict[str, Any]:
    """The fields of ``fw_node_params`` (firmware/node/fw_node.h), in its order, for one mode:
    the settings hil's controller node runs with, from the functions that give them to it."""
    from hil.links.can.profiles import DEFAULT_PROFILE
    from hil.links.open import ACCEPTS, receive_settings
    from hil.nodes.runner import controller_options

    h = scenario.hil
    if h.dbc is not None or h.ids or h.e2e_profile != DEFAULT_PROFILE:
        raise GenError(
            f"{where}: the firmware speaks hil's built-in layout ({DEFAULT_PROFILE}, the DBC's ids); "
            "this scenario moves ids, chooses another E2E profile or a user DBC"
        )
    rs = receive_settings(scenario, lockstep, ACCEPTS["controller"])
    seq = rs.sequence["plant_state"]  # type: ignore[index]
    pl = rs.plausibility
    opt = controller_options(scenario, lockstep, None)
    return {
        "ts": scenario.ts,
        "lockstep": int(lockstep),
        "rx": {
            "seq": {
                "max_delta": seq.max_delta,
                "sync_frames": seq.sync_frames,
                "initial_sync": seq.sync_frames if seq.initial_sync is None else seq.initial_sync,
                "by_repeat": int(seq.by_repeat),
                "silence": float(seq.silence),
            },
            "x1_min": float(pl.x1[0]),
            "x1_max": float(pl.x1[1]),
            "x2_min": float(pl.x2[0]),
            "x2_max": float(pl.x2[1]),
            "dx1_per_sample": pl.per_sample("dx1_rate"),
            "dx2_per_sample": pl.per_sample("dx2_rate"),
        },
        "max_state_age": opt.state_age_limit,
        "recover_cycles": opt.recover_cycles,
        "safe_command": float(opt.safe_command),
        "u_min": float(opt.command_limits[0]),
        "u_max": float(opt.command_limits[1]),
        "max_periods": opt.max_periods,
    }


def builtin_scenarios_loaded() -> list[tuple[str, str, Scenario]]:
    """(name, source, scenario) of every built-in scenario, sorted by name."""
    return [(name, f"hil/configs/{path.name}", load_scenario(path)) for name, path in builtin_scenarios().items()]


def render_node(scenarios: Iterable[tuple[str, str, Scenario]]) -> str:
    """``node_params.h``'s text: each scenario's node settings, real time and lockstep."""
    scenarios = list(scenarios)
    out = [
        f"/* GENERATED by `{COMMAND}` from hil's own settings of its controller node",
        " * (hil.nodes.runner.controller_options, hil.links.open.receive_settings) for each built-in",
        " * scenario: never edit this file. Change the scenario's [hil] table and run the generator",
        " * again; tests/test_firmware_sil.py fails while this file is stale.",
        " *",
        " * Every double is a C99 hexadecimal literal, the exact bits hil computes with. */",
        "#ifndef FW_GENERATED_NODE_PARAMS_H",
        "#define FW_GENERATED_NODE_PARAMS_H",
        "",
        '#include "../node/fw_node.h"',
        "",
    ]
    table = []
    for name, source, sc in scenarios:
        up = c_ident(name).upper()
        out.append(f"/* ---- {name} ({source}) ---- */")
        out.append("")
        refs = []
        for lockstep in (False, True):
            mode = "LOCKSTEP" if lockstep else "REALTIME"
            values = node_values(sc, lockstep, f"{name}: [hil]")
            out.append(_struct("fw_node_params", f"FW_{up}_NODE_{mode}", values))
            refs.append(f"&FW_{up}_NODE_{mode}")
        table.append(f'    {{"{name}", {refs[0]}, {refs[1]}}},')
    out += [
        "/* The scenarios by name: fw_node_params_find(name, lockstep) (node/fw_node_params.c). */",
        f"#define FW_NODE_SCENARIO_COUNT {len(scenarios)}",
        "static const fw_node_scenario FW_NODE_SCENARIOS[FW_NODE_SCENARIO_COUNT] = {",
        *table,
        "};",
        "",
        "#endif /* FW_GENERATED_NODE_PARAMS_H */",
        "",
    ]
    return "\n".join(out)


def _check(path: Path, name: str, text: str) -> bool:
    """Whether ``path`` holds ``text``; one line on stderr naming it when not."""
    try:
        current = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        print(f"{name} is missing: run {COMMAND}", file=sys.stderr)
        return False
    if current != text:
        print(f"{name} is stale (it differs from what {COMMAND} generates): run {COMMAND}", file=sys.stderr)
        return False
    return True


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=COMMAND, description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a header differs from what would be generated")
    ap.add_argument("--output", type=Path, default=HEADER, help=f"where to write (default {HEADER_NAME})")
    ap.add_argument(
        "--node-output", type=Path, default=NODE_HEADER, help=f"the node's header (default {NODE_HEADER_NAME})"
    )
    args = ap.parse_args(argv)
    name = HEADER_NAME if args.output == HEADER else str(args.output)
    node_name = NODE_HEADER_NAME if args.node_output == NODE_HEADER else str(args.node_output)
    try:
        text = render(builtin_entries())
        node_text = render_node(builtin_scenarios_loaded())
    except (GenError, ValueError) as exc:  # a ParamError or ConfigError is a ValueError too
        print(f"gen_params: error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        return 0 if _check(args.output, name, text) and _check(args.node_output, node_name, node_text) else 1
    for path, shown, body in ((args.output, name, text), (args.node_output, node_name, node_text)):
        path.parent.mkdir(parents=True, exist_ok=True)
        # newline="\n": the same bytes on every platform, so --check compares like with like.
        with open(path, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(body)
        print(f"wrote {shown} ({len(body.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
