"""``uchain export``: a relay policy as ONNX, portable C, or a Crazyflie app.

Formats:

- ``c``: the whole onboard step of one relay (per-link Kalman filters, the
  observation, the policy, the safety rules) as portable C99, float32, no
  dynamic memory, no libm; a header with the parameters of the radio preset
  and the observation layout; a host harness that replays recorded inputs.
  It follows :class:`uchain_marl.deploy.onboard.OnboardStep`.
- ``onnx``: a learned network with its observation normalisation and action
  clip (input ``obs`` (N, OBS_SIZE) float32, output ``action`` (N, 1)). The
  analytic U-Chain policies have no network: asking for one is an error.
- ``crazyflie-app``: an out-of-tree app for the Bitcraze firmware wrapping the
  ``c`` step (P2P neighbour packets, a control task, status broadcasts, hover
  setpoints, a ``uchain`` log group and parameters).

Learned policies are the multilayer perceptrons of
:mod:`uchain_marl.policies.learned` (its file format, its evaluation:
normalisation ``clip((obs - mean) / sqrt(var + eps), +-clip)``, dense layers
with tanh or linear activations, the action ``clip(mean, -1, 1) * active``, and
around them the policy's action schedule, whose stages emit their own C and ONNX
(:mod:`uchain_marl.schedule`); the C and ONNX exports evaluate exactly that, in float32.

Output is written to a temporary folder next to ``--out`` and renamed into
place: a failed export leaves nothing half-written. An existing non-empty
``--out`` is refused unless ``--force``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from importlib import resources
from pathlib import Path
from string import Template

import numpy as np

from .. import limits
from ..errors import UChainError
from ..policies.base import Policy
from ..policies.learned import MLPPolicy
from ..policies.registry import make_policy
from ..policies.uchain import FirmwarePolicy, ScheduledUChainPolicy, UChainPolicy
from ..schedule.emit import OnnxGraph, c_state_defines, next_state
from ..sim.observation import (
    OBS_FIELDS,
    OBS_HIGH,
    OBS_LAYOUT_VERSION,
    OBS_LOW,
    OBS_SIZE,
    RSSI_CENTER_DB,
    RSSI_SCALE_DB,
    VAR_SCALE_DB2,
    layout_description,
    sway_weights,
)
from ..sim.radio import RadioParams, radio_preset
from .codegen import CodegenError, c_float, c_identifier, c_int, c_string, json_text, plain_text
from .onboard import INPUT_FIELDS, INPUT_SIZE, link_timeout_steps

FORMATS = ("onnx", "c", "crazyflie-app")
#: the preset exports fly under unless told otherwise: the Crazyflie firmware's
DEFAULT_RADIO = "firmware"
#: ONNX opset of the exported graph (onnxruntime >= 1.17 runs it)
ONNX_OPSET = 17
#: the RadioParams fields the onboard step reads, emitted as UCHAIN_<NAME> in the C header
ONBOARD_PARAMS = (
    "control_dt_s", "rssi_lost_db", "rssi_takeoff_db", "rssi_too_close_db", "link_timeout_s",
    "kalman_a_db_per_m", "kalman_q_db2", "kalman_slow_q_db2", "kalman_r_db2", "kalman_p0_db2",
    "settle_band_db", "settle_time_scale_s",
    "max_speed_mps",
    "rollback_speed_mps", "push_speed_mps", "lipschitz_k_db_per_m",
)
#: of those, the ones the Crazyflie app lets the host tune as firmware parameters
TUNABLE_PARAMS = ("rssi_lost_db", "rssi_takeoff_db", "rssi_too_close_db", "rollback_speed_mps",
                  "push_speed_mps")


#: the largest count or size the generated C writes as a plain ``int`` literal (C guarantees an
#: int holds at least 16 bits)
C_INT_MAX = 2**15 - 1


class ExportError(UChainError):
    """A policy, format or output folder the export cannot use."""


# ----------------------------------------------------------------- resolution
def resolve_policy(spec: str | Policy) -> Policy:
    """A policy name, a learned-policy path (``.json``, ``.npz`` or folder) or a Policy."""
    if isinstance(spec, Policy):
        return spec
    try:
        return make_policy(spec)
    except ValueError as exc:
        raise ExportError(str(exc)) from None


def mlp_of(policy: Policy) -> MLPPolicy | None:
    """The network of a learned policy (None for the analytic ones)."""
    return policy if isinstance(policy, MLPPolicy) else None


def normalisation_inv_std(mlp: MLPPolicy) -> np.ndarray:
    """1 / sqrt(var + epsilon) in float32, the way :class:`MLPPolicy` evaluates it."""
    return (1.0 / np.sqrt(mlp.obs_var + np.float32(mlp.obs_epsilon))).astype(np.float32)


def _check_exportable(policy: Policy) -> None:
    if isinstance(policy, ScheduledUChainPolicy):  # a UChainPolicy the C law does not cover
        raise ExportError(
            f"{policy.name}: the exported law is Eq. 12 alone, without momentum or annealing; "
            "export an MLP trained from it instead (uchain train with a teacher)"
        )
    mlp = mlp_of(policy)
    if isinstance(policy, UChainPolicy | FirmwarePolicy) or mlp is not None:
        return
    raise ExportError(
        f"{policy.name}: cannot export this kind of policy ({type(policy).__name__}); "
        "the U-Chain policies and MLP networks can be exported"
    )


def resolve_radio(spec: str | RadioParams | None, policy: Policy) -> RadioParams:
    """The preset: given, else the learned policy's own, else DEFAULT_RADIO.

    ``spec`` may be a preset name or a JSON file of overrides (optionally with ``preset``).
    """
    if isinstance(spec, RadioParams):
        return spec
    if spec is None:
        mlp = mlp_of(policy)
        trained_under = mlp.training.get("radio") if mlp is not None else None
        spec = trained_under if isinstance(trained_under, str) else DEFAULT_RADIO
    if spec.endswith(".json"):
        spec = limits.read_json(spec, ExportError, "not a usable radio JSON file: ")
    try:
        return radio_preset(spec)
    except ValueError as exc:
        raise ExportError(str(exc)) from None


# ------------------------------------------------------------------ rendering
def _template(*parts: str) -> Template:
    return Template(resources.files(__package__).joinpath("templates", *parts).read_text())


def _names(policy: Policy, params: RadioParams) -> dict[str, str]:
    """The policy's and the preset's names as every template writes them (see codegen)."""
    return {"policy_name": plain_text(policy.name, "policy name"),
            "radio_name": plain_text(params.name, "radio preset name")}


def _c_array(values: np.ndarray, field: str, per_line: int = 6) -> str:
    items = [c_float(v, field) for v in np.asarray(values, dtype=np.float64).ravel()]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "\n  " + ",\n  ".join(lines) + "\n"


def _policy_defines(policy: Policy) -> str:
    mlp = mlp_of(policy)
    if mlp is not None:
        layers = [f"{c_int(w.shape[0], f'layers[{k}] width', 1, C_INT_MAX)} "
                  f"{plain_text(activation, f'layers[{k}].activation')}"
                  for k, (w, _, activation) in enumerate(mlp.layers)]
        return (f"#define UCHAIN_POLICY_MLP 1\n"
                f"/* layers after the observation: {', '.join(layers)} */\n")
    if isinstance(policy, FirmwarePolicy):
        lines = {
            "UCHAIN_POLICY_SIGNAL_RAW": "0",
            "UCHAIN_POLICY_BANG_BANG": "1",
            "UCHAIN_POLICY_DEAD_BAND_DB": c_float(policy.dead_band_db, "dead_band_db"),
            "UCHAIN_POLICY_BANG_BANG_SPEED_MPS": c_float(policy.speed_mps, "speed_mps"),
        }
    else:
        lines = {
            "UCHAIN_POLICY_SIGNAL_RAW": "1" if policy.signal == "raw" else "0",
            "UCHAIN_POLICY_BANG_BANG": "0",
            "UCHAIN_POLICY_TOLERANCE_DB": c_float(policy.tolerance_db, "tolerance_db"),
            "UCHAIN_POLICY_K_DB_PER_M": c_float(policy.k_db_per_m, "k_db_per_m"),
        }
    return "".join(f"#define {name} {value}\n" for name, value in lines.items())


def _config_header(policy: Policy, params: RadioParams, runtime_thresholds: bool) -> str:
    param_defines = "".join(
        f"#define UCHAIN_{c_identifier(name.upper(), name)} {c_float(getattr(params, name), name)}\n"
        for name in ONBOARD_PARAMS if name not in TUNABLE_PARAMS
    )
    keep, gain = sway_weights(params.control_dt_s, params.sway_time_s)
    sway_time = c_float(params.sway_time_s, "sway_time_s")
    param_defines += (f"/* the sway average's weights (sway_time_s = {sway_time} s) */\n"
                      f"#define UCHAIN_SWAY_KEEP {c_float(keep, 'sway keep weight')}\n"
                      f"#define UCHAIN_SWAY_GAIN {c_float(gain, 'sway gain')}\n")
    tunable_defines = "".join(
        f"#define UCHAIN_DEFAULT_{c_identifier(name.upper(), name)} {c_float(getattr(params, name), name)}\n"
        f"#if UCHAIN_RUNTIME_THRESHOLDS\n"
        f"extern float uchain_param_{name};\n"
        f"#define UCHAIN_{name.upper()} uchain_param_{name}\n"
        f"#else\n"
        f"#define UCHAIN_{name.upper()} UCHAIN_DEFAULT_{name.upper()}\n"
        f"#endif\n"
        for name in TUNABLE_PARAMS
    )
    obs_defines = "".join(
        f"#define UCHAIN_OBS_{c_identifier(name.upper(), 'observation field')} {k} "
        f"/* {plain_text(meaning, f'observation field {name}')} */\n"
        for k, (name, meaning) in enumerate(OBS_FIELDS)
    )
    mlp = mlp_of(policy)
    return _template("c", "uchain_config.h.in").substitute(
        **_names(policy, params), policy_name_literal=c_string(policy.name, "policy name"),
        param_defines=param_defines, runtime_thresholds=int(runtime_thresholds),
        tunable_defines=tunable_defines,
        link_timeout_periods=c_int(link_timeout_steps(params), "link_timeout_periods", 1, C_INT_MAX),
        obs_version=c_int(OBS_LAYOUT_VERSION, "observation layout version", 0, C_INT_MAX),
        obs_size=c_int(OBS_SIZE, "observation size", 1, C_INT_MAX),
        rssi_center_db=c_float(RSSI_CENTER_DB, "RSSI_CENTER_DB"),
        rssi_scale_db=c_float(RSSI_SCALE_DB, "RSSI_SCALE_DB"),
        var_scale_db2=c_float(VAR_SCALE_DB2, "VAR_SCALE_DB2"), obs_low=c_float(OBS_LOW, "OBS_LOW"),
        obs_high=c_float(OBS_HIGH, "OBS_HIGH"),
        obs_defines=obs_defines, policy_defines=_policy_defines(policy),
        state_defines=c_state_defines(mlp.schedule.state_names if mlp is not None else ()),
    )


def _mlp_source(policy: Policy, mlp: MLPPolicy) -> str:
    arrays, calls = [], []
    buffers = ("a", "b")
    for k, (weight, bias, activation) in enumerate(mlp.layers):
        n_out, n_in = weight.shape
        arrays.append(f"static const float layer_{k}_weight[{n_out * n_in}] = "
                      f"{{{_c_array(weight, f'layers[{k}].weight')}}};\n")
        arrays.append(f"static const float layer_{k}_bias[{n_out}] = "
                      f"{{{_c_array(bias, f'layers[{k}].bias')}}};\n")
        src, dst = buffers[k % 2], buffers[(k + 1) % 2]
        calls.append(f"  dense(layer_{k}_weight, layer_{k}_bias, {n_out}, {n_in}, {src}, {dst}, "
                     f"{int(activation == 'tanh')}); /* {activation} */")
    calls.append(f"  mean = {buffers[len(mlp.layers) % 2]}[0];")
    widths = [OBS_SIZE] + [w.shape[0] for w, _, _ in mlp.layers]
    observation_code = mlp.schedule.c_observation()
    return _template("c", "uchain_policy_mlp.c").substitute(
        policy_name=plain_text(policy.name, "policy name"),
        n_layers=c_int(len(mlp.layers), "layers", 1, C_INT_MAX),
        obs_clip=c_float(mlp.obs_clip, "normalisation clip"),
        max_width=c_int(max(widths), "layers width", 1, C_INT_MAX),
        obs_mean=_c_array(mlp.obs_mean, "normalisation mean"),
        obs_inv_std=_c_array(normalisation_inv_std(mlp), "normalisation var"),
        layer_arrays="".join(arrays), layer_calls="\n".join(calls), schedule_code=mlp.schedule.c_action(),
        observation_code=observation_code,
        observation_declaration="  float leaned[UCHAIN_OBS_SIZE];\n" if observation_code else "",
    )


#: how the harness stores each input field (INPUT_FIELDS order)
_HARNESS_FIELDS = {
    "active": ("active", "uint8"),
    "front_id": ("neighbour_id[UCHAIN_FRONT]", "int16"),
    "back_id": ("neighbour_id[UCHAIN_BACK]", "int16"),
    "front_received": ("received[UCHAIN_FRONT]", "uint8"),
    "front_raw_db": ("raw_db[UCHAIN_FRONT]", "float"),
    "front_speed_mps": ("neighbour_speed_mps[UCHAIN_FRONT]", "float"),
    "back_received": ("received[UCHAIN_BACK]", "uint8"),
    "back_raw_db": ("raw_db[UCHAIN_BACK]", "float"),
    "back_speed_mps": ("neighbour_speed_mps[UCHAIN_BACK]", "float"),
    "own_speed_mps": ("own_speed_mps", "float"),
    "front_is_head": ("front_is_head", "uint8"),
    "back_is_base": ("back_is_base", "uint8"),
    "lateral_speed_mps": ("lateral_speed_mps", "float"),
}


def _harness_source() -> str:
    assignments, doc = [], []
    for k, (name, meaning) in enumerate(INPUT_FIELDS):
        member, kind = _HARNESS_FIELDS[name]
        if kind == "uint8":
            value = f"(uint8_t)(value[{k}] > 0.0)"
        elif kind == "int16":
            value = f"(int16_t)value[{k}]"
        else:
            value = f"(float)value[{k}]"
        assignments.append(f"  input->{member} = {value};")
        doc.append(f" *   {k:2d} {c_identifier(name, 'input field')}: "
                   f"{plain_text(meaning, f'input field {name}')}\n")
    return _template("c", "uchain_host_harness.c").substitute(
        input_size=INPUT_SIZE, input_doc="".join(doc), parse_assignments="\n".join(assignments)
    )


def portable_sources(policy: Policy, params: RadioParams, runtime_thresholds: bool = False) -> dict[str, str]:
    """File name -> text of the portable step (no harness).

    ``runtime_thresholds``: the thresholds of :data:`TUNABLE_PARAMS` are variables
    the including program defines (the Crazyflie app's parameters).
    """
    mlp = mlp_of(policy)
    if mlp is not None:
        policy_source = _mlp_source(policy, mlp)
    else:
        policy_source = _template("c", "uchain_policy_law.c").substitute(
            policy_name=plain_text(policy.name, "policy name"))
    return {
        "uchain_config.h": _config_header(policy, params, runtime_thresholds),
        "uchain_step.h": _template("c", "uchain_step.h").template,
        "uchain_step.c": _template("c", "uchain_step.c").template,
        "uchain_policy.c": policy_source,
    }


def _manifest(policy: Policy, params: RadioParams, fmt: str) -> str:
    manifest = {
        "format": fmt,
        "policy": policy.describe(),
        "radio": params.to_json(),
        "observation": layout_description(),
        "inputs": [name for name, _ in INPUT_FIELDS],
        "link_timeout_periods": link_timeout_steps(params),
    }
    return json_text(manifest, "manifest.json")


def _c_files(policy: Policy, params: RadioParams) -> dict[str, str]:
    files = portable_sources(policy, params)
    files["uchain_host_harness.c"] = _harness_source()
    files["Makefile"] = _template("c", "Makefile").template
    files["README.md"] = _template("c", "README.md").substitute(**_names(policy, params))
    files["manifest.json"] = _manifest(policy, params, "c")
    return files


def _app_files(policy: Policy, params: RadioParams) -> dict[str, str]:
    sources = portable_sources(policy, params, runtime_thresholds=True)
    files = {f"src/{name}": text for name, text in sources.items()}
    for name in ("Makefile", "Kbuild", "app-config", "src/Kbuild", "src/uchain_app.c"):
        files[name] = _template("crazyflie_app", name).template
    files["README.md"] = _template("crazyflie_app", "README.md").substitute(**_names(policy, params))
    files["manifest.json"] = _manifest(policy, params, "crazyflie-app")
    return files


def onnx_model(mlp: MLPPolicy, params: RadioParams | None = None):
    """The network as an ONNX ModelProto: obs (N, OBS_SIZE) float32 -> action (N, 1).

    The graph is :meth:`MLPPolicy.act`: the action schedule's observation stages if it has
    any, normalisation, the layers, the clip to [-1, 1], the schedule's gain and term stages
    (they read ``params``' top speed, settle time scale and s_min), times the ``active``
    field. Each per-relay state of the schedule (the drift integral's ``drift``, m/s) adds
    an input ``NAME`` (N, 1) and an output ``NAME_next`` (N, 1): the state before and
    after the step, which the caller carries from step to step.
    """
    from onnx import helper

    schedule = mlp.schedule
    if schedule and params is None:
        raise ExportError(f"{mlp.name}: a network with an action schedule needs the radio preset")
    g = OnnxGraph()
    obs = schedule.onnx_observation(g, "obs", params) if schedule else "obs"
    centred = g.node("Sub", [obs, g.const("obs_mean", mlp.obs_mean.astype(np.float32))], "centred")
    scaled = g.node("Mul", [centred, g.const("obs_inv_std", normalisation_inv_std(mlp))], "scaled")
    x = g.node("Clip", [scaled, g.scalar("obs_clip_low", -mlp.obs_clip),
                        g.scalar("obs_clip_high", mlp.obs_clip)], "x0")
    for k, (weight, bias, activation) in enumerate(mlp.layers):
        x = g.node("Gemm", [x, g.const(f"layer_{k}_weight_t", weight.T.astype(np.float32)),
                            g.const(f"layer_{k}_bias", bias.astype(np.float32))], f"z{k}")
        if activation == "tanh":
            x = g.node("Tanh", [x], f"x{k + 1}")
    clipped = g.node("Clip", [x, g.scalar("action_low", -1.0), g.scalar("action_high", 1.0)], "clipped")
    if schedule:
        clipped = schedule.onnx_action(g, clipped, obs, params)
    active = g.to_float(g.node("Greater", [g.field(obs, "active"), g.scalar("zero", 0.0)], "is_active"),
                        "active_gate")
    g.node("Mul", [clipped, active], "action")
    states = schedule.state_names
    inputs = [g.float_input("obs", OBS_SIZE), *(g.float_input(name, 1) for name in states)]
    outputs = [g.float_input("action", 1), *(g.float_input(next_state(name), 1) for name in states)]
    graph = helper.make_graph(g.nodes, "uchain_relay_policy", inputs, outputs, g.initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
                              producer_name="uchain-marl")
    model.doc_string = (f"{plain_text(mlp.name, 'policy name')}: relay observation "
                        f"(layout v{OBS_LAYOUT_VERSION}) -> "
                        "action in [-1, 1] (0 when not active)")
    for name in states:
        model.doc_string += (f"; the action schedule's state {name!r} is carried: feed each relay's "
                             f"{next_state(name)} back as its {name} on the next step, 0 at the start")
    return model


def _onnx_files(policy: Policy, params: RadioParams) -> dict[str, str | bytes]:
    mlp = mlp_of(policy)
    if mlp is None:
        raise ExportError(
            f"{policy.name}: an analytic policy has no network to export as onnx; "
            "use --format c or crazyflie-app"
        )
    import onnx

    model = onnx_model(mlp, params)
    onnx.checker.check_model(model)
    return {"policy.onnx": model.SerializeToString(), "manifest.json": _manifest(policy, params, "onnx")}


# -------------------------------------------------------------------- writing
def _write_atomically(files: dict[str, str | bytes], out: Path, force: bool) -> None:
    """Write into a temporary sibling folder, then rename it to ``out``."""
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not force:
        raise ExportError(f"{out}: folder exists and is not empty (use --force to replace it)")
    try:
        _stage_and_rename(files, out)
    except OSError as exc:
        raise ExportError(f"{out}: cannot write the export ({exc})") from None


def _stage_and_rename(files: dict[str, str | bytes], out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        for name, content in files.items():
            path = staging / name
            path.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, bytes):
                path.write_bytes(content)
            else:
                path.write_text(content)
        if out.exists():
            retired = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent)) / out.name
            out.rename(retired)
            try:
                staging.rename(out)
            except OSError:
                retired.rename(out)  # put the old folder back: never half-replaced
                raise
            shutil.rmtree(retired.parent, ignore_errors=True)
        else:
            staging.rename(out)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def export_policy(policy: str | Policy, fmt: str, out: str | Path,
                  radio: str | RadioParams | None = None, force: bool = False) -> Path:
    """Export ``policy`` in format ``fmt`` to the folder ``out``; returns the folder."""
    if fmt not in FORMATS:
        raise ExportError(f"--format: unknown format {fmt!r}; one of {', '.join(FORMATS)}")
    pol = resolve_policy(policy)
    _check_exportable(pol)
    params = resolve_radio(radio, pol)
    pol.bind(params)
    builders = {"c": _c_files, "crazyflie-app": _app_files, "onnx": _onnx_files}
    try:
        files = builders[fmt](pol, params)
    except CodegenError as exc:  # a value that cannot be written into the sources: name its origin
        origin = policy if isinstance(policy, str) else "policy"
        raise ExportError(f"{origin}: {exc}") from None
    out = Path(out)
    _write_atomically(files, out, force)
    return out


# ------------------------------------------------------------------------ CLI
def add_export_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``uchain export`` subcommand."""
    p = subparsers.add_parser("export", help="export a relay policy as ONNX, C or a Crazyflie app")
    p.add_argument("--policy", required=True,
                   help="uchain-k, uchain-t0, uchain-t5, uchain-firmware, ppo, or a policy file")
    p.add_argument("--format", required=True, choices=FORMATS, dest="format")
    p.add_argument("--out", required=True, help="output folder (created; must be empty unless --force)")
    p.add_argument("--radio", default=None,
                   help=f"radio preset name or JSON file of overrides (default: the policy's, else "
                        f"{DEFAULT_RADIO!r})")
    p.add_argument("--force", action="store_true", help="replace a non-empty output folder")
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    """Run ``uchain export``; expected problems print one line and return 2."""
    try:
        out = export_policy(args.policy, args.format, args.out, radio=args.radio, force=args.force)
    except UChainError as exc:
        print(f"uchain export: error: {exc}", file=sys.stderr)
        return 2
    print(f"uchain export: wrote {args.format} export of {args.policy} to {out}")
    return 0
