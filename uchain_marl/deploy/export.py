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
with tanh or linear activations, the action ``clip(mean, -1, 1) * active``);
the C and ONNX exports evaluate exactly that, in float32.

Output is written to a temporary folder next to ``--out`` and renamed into
place: a failed export leaves nothing half-written. An existing non-empty
``--out`` is refused unless ``--force``.
"""

from __future__ import annotations

import argparse
import json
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
from ..policies.learned import LEAN_LOWERED, LEAN_RAISED, MLPPolicy
from ..policies.registry import make_policy
from ..policies.uchain import FirmwarePolicy, ScheduledUChainPolicy, UChainPolicy
from ..sim.observation import (
    OBS_FIELDS,
    OBS_HIGH,
    OBS_INDEX,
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


def random_mlp(rng: np.random.Generator, hidden: tuple[int, ...] = (64, 64),
               name: str = "random-mlp") -> MLPPolicy:
    """A randomly initialised learned policy (tanh hidden layers, linear output): tests, benchmarks."""
    widths = (OBS_SIZE, *hidden, 1)
    layers = [
        (rng.normal(0.0, 1.0 / np.sqrt(n_in), (n_out, n_in)), rng.normal(0.0, 0.1, n_out),
         "tanh" if k < len(hidden) else "linear")
        for k, (n_in, n_out) in enumerate(zip(widths[:-1], widths[1:], strict=True))
    ]
    return MLPPolicy(layers, rng.normal(0.0, 0.5, OBS_SIZE), rng.uniform(0.2, 2.0, OBS_SIZE), name=name)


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


def c_float(value: float) -> str:
    """A float32 C literal that reads back as the same float32."""
    text = str(np.float32(value))  # numpy prints the shortest text that reads back the same
    if "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
        text += ".0"
    return text + "f"


def _c_array(values: np.ndarray, per_line: int = 6) -> str:
    items = [c_float(v) for v in np.asarray(values, dtype=np.float64).ravel()]
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "\n  " + ",\n  ".join(lines) + "\n"


def _policy_defines(policy: Policy) -> str:
    mlp = mlp_of(policy)
    if mlp is not None:
        layers = [f"{w.shape[0]} {activation}" for w, _, activation in mlp.layers]
        return (f"#define UCHAIN_POLICY_MLP 1\n"
                f"/* layers after the observation: {', '.join(layers)} */\n")
    if isinstance(policy, FirmwarePolicy):
        lines = {
            "UCHAIN_POLICY_SIGNAL_RAW": "0",
            "UCHAIN_POLICY_BANG_BANG": "1",
            "UCHAIN_POLICY_DEAD_BAND_DB": c_float(policy.dead_band_db),
            "UCHAIN_POLICY_BANG_BANG_SPEED_MPS": c_float(policy.speed_mps),
        }
    else:
        lines = {
            "UCHAIN_POLICY_SIGNAL_RAW": "1" if policy.signal == "raw" else "0",
            "UCHAIN_POLICY_BANG_BANG": "0",
            "UCHAIN_POLICY_TOLERANCE_DB": c_float(policy.tolerance_db),
            "UCHAIN_POLICY_K_DB_PER_M": c_float(policy.k_db_per_m),
        }
    return "".join(f"#define {name} {value}\n" for name, value in lines.items())


def _config_header(policy: Policy, params: RadioParams, runtime_thresholds: bool) -> str:
    param_defines = "".join(
        f"#define UCHAIN_{name.upper()} {c_float(getattr(params, name))}\n"
        for name in ONBOARD_PARAMS if name not in TUNABLE_PARAMS
    )
    keep, gain = sway_weights(params.control_dt_s, params.sway_time_s)
    param_defines += (f"/* the sway average's weights (sway_time_s {params.sway_time_s:g} s) */\n"
                      f"#define UCHAIN_SWAY_KEEP {c_float(keep)}\n#define UCHAIN_SWAY_GAIN {c_float(gain)}\n")
    tunable_defines = "".join(
        f"#define UCHAIN_DEFAULT_{name.upper()} {c_float(getattr(params, name))}\n"
        f"#if UCHAIN_RUNTIME_THRESHOLDS\n"
        f"extern float uchain_param_{name};\n"
        f"#define UCHAIN_{name.upper()} uchain_param_{name}\n"
        f"#else\n"
        f"#define UCHAIN_{name.upper()} UCHAIN_DEFAULT_{name.upper()}\n"
        f"#endif\n"
        for name in TUNABLE_PARAMS
    )
    obs_defines = "".join(
        f"#define UCHAIN_OBS_{name.upper()} {k} /* {meaning} */\n"
        for k, (name, meaning) in enumerate(OBS_FIELDS)
    )
    return _template("c", "uchain_config.h.in").substitute(
        policy_name=policy.name, radio_name=params.name, param_defines=param_defines,
        runtime_thresholds=int(runtime_thresholds), tunable_defines=tunable_defines,
        link_timeout_periods=link_timeout_steps(params), obs_version=OBS_LAYOUT_VERSION,
        obs_size=OBS_SIZE, rssi_center_db=c_float(RSSI_CENTER_DB), rssi_scale_db=c_float(RSSI_SCALE_DB),
        var_scale_db2=c_float(VAR_SCALE_DB2), obs_low=c_float(OBS_LOW), obs_high=c_float(OBS_HIGH),
        obs_defines=obs_defines, policy_defines=_policy_defines(policy),
    )


def _mlp_source(policy: Policy, mlp: MLPPolicy) -> str:
    arrays, calls = [], []
    buffers = ("a", "b")
    for k, (weight, bias, activation) in enumerate(mlp.layers):
        n_out, n_in = weight.shape
        arrays.append(f"static const float layer_{k}_weight[{n_out * n_in}] = {{{_c_array(weight)}}};\n")
        arrays.append(f"static const float layer_{k}_bias[{n_out}] = {{{_c_array(bias)}}};\n")
        src, dst = buffers[k % 2], buffers[(k + 1) % 2]
        calls.append(f"  dense(layer_{k}_weight, layer_{k}_bias, {n_out}, {n_in}, {src}, {dst}, "
                     f"{int(activation == 'tanh')}); /* {activation} */")
    calls.append(f"  mean = {buffers[len(mlp.layers) % 2]}[0];")
    widths = [OBS_SIZE] + [w.shape[0] for w, _, _ in mlp.layers]
    lean = _lean_c(mlp.schedule)
    return _template("c", "uchain_policy_mlp.c").substitute(
        policy_name=policy.name, n_layers=len(mlp.layers), obs_clip=c_float(mlp.obs_clip),
        max_width=max(widths), obs_mean=_c_array(mlp.obs_mean),
        obs_inv_std=_c_array(normalisation_inv_std(mlp)),
        layer_arrays="".join(arrays), layer_calls="\n".join(calls), schedule_code=_schedule_c(mlp.schedule),
        lean_code=lean, lean_declaration="  float leaned[UCHAIN_OBS_SIZE];\n" if lean else "",
    )


def _lean_c(schedule: dict | None) -> str:
    """MLPPolicy's step 0 (policies.learned.leaned_observation) into a local copy, in float."""
    if schedule is None or "base_lean_db" not in schedule:
        return ""
    band = c_float(schedule["base_lean_band_db"])
    lines = [
        "  /* the base-margin lean (uchain_marl.policies.learned.leaned_observation, step 0): next to",
        "     the base, the back link reads worse by up to the lean within the band under s_min */",
        "  for (i = 0; i < UCHAIN_OBS_SIZE; i++) {",
        "    leaned[i] = observation_in[i];",
        "  }",
        "  if (leaned[UCHAIN_OBS_BACK_IS_BASE] > 0.5f && leaned[UCHAIN_OBS_BACK_FILTERED_VALID] > 0.5f) {",
        "    float back = leaned[UCHAIN_OBS_BACK_FILTERED] * UCHAIN_RSSI_SCALE_DB + UCHAIN_RSSI_CENTER_DB;",
        f"    float ramp = (back - (UCHAIN_RSSI_TAKEOFF_DB - {band})) / {band};",
        "    float shift;",
        "    ramp = ramp < 0.0f ? 0.0f : (ramp > 1.0f ? 1.0f : ramp);",
        f"    shift = {c_float(schedule['base_lean_db'] / RSSI_SCALE_DB)} * ramp;",
    ]
    lines += [f"    leaned[UCHAIN_OBS_{name.upper()}] += shift;" for name in LEAN_RAISED]
    lines += ["    if (leaned[UCHAIN_OBS_BACK_RAW_VALID] > 0.5f) {",
              "      leaned[UCHAIN_OBS_BACK_RAW] += shift;",
              "    }"]
    lines += [f"    leaned[UCHAIN_OBS_{name.upper()}] -= shift;" for name in LEAN_LOWERED]
    lines += ["  }", "  observation = leaned;", ""]
    return "\n".join(lines)


#: the largest ``settled`` field the schedule reads (float32: 1 - 1e-9 would round to 1)
SETTLED_MAX_F32 = 1.0 - 1e-6


def _schedule_c(schedule: dict | None) -> str:
    """MLPPolicy's step 4 (policies.uchain.scheduled_speed_mps) on ``mean``, in float."""
    if schedule is None:
        return ""
    lines = ["  {",
             "    /* uchain-ma's schedule after the network (uchain_marl.policies.learned, step 4) */",
             "    float speed = mean * UCHAIN_MAX_SPEED_MPS;"]
    if schedule["anneal_s"] is not None:
        lines += [
            "    float settled = observation[UCHAIN_OBS_SETTLED];",
            f"    settled = settled < 0.0f ? 0.0f : (settled > {c_float(SETTLED_MAX_F32)} ? "
            f"{c_float(SETTLED_MAX_F32)} : settled);",
        ]
        if schedule.get("reset_db") is not None:
            lines += [
                "    if (observation[UCHAIN_OBS_FRONT_FILTERED_VALID] > 0.0f "
                "&& observation[UCHAIN_OBS_BACK_FILTERED_VALID] > 0.0f) {",
                "      float spread = (observation[UCHAIN_OBS_FRONT_FILTERED]"
                " - observation[UCHAIN_OBS_BACK_FILTERED]) * UCHAIN_RSSI_SCALE_DB;",
                f"      if ((spread < 0.0f ? -spread : spread) > {c_float(schedule['reset_db'])}) {{",
                "        settled = 0.0f; /* the annealing restarts while the links are pulled apart */",
                "      }",
                "    }",
            ]
        lines += [
            f"    speed = speed / (1.0f + settled / (1.0f - settled) * UCHAIN_SETTLE_TIME_SCALE_S / "
            f"{c_float(schedule['anneal_s'])});",
        ]
    if "drift_gain" in schedule:
        limit = c_float(schedule["drift_max_mps"])
        lines += [
            "    {",
            "      /* the drift integral: grows while the relay sways, decays otherwise */",
            "      float drift = state->policy_drift_mps;",
            f"      if (observation[UCHAIN_OBS_SWAY] * (UCHAIN_MAX_SPEED_MPS * UCHAIN_MAX_SPEED_MPS) > "
            f"{c_float(schedule['drift_sway_mps'] ** 2)}) {{",
            f"        drift = drift + {c_float(schedule['drift_gain'])} * speed;",
            "      } else {",
            f"        drift = {c_float(schedule['drift_leak'])} * drift;",
            "      }",
            f"      drift = drift < -{limit} ? -{limit} : (drift > {limit} ? {limit} : drift);",
            "      state->policy_drift_mps = observation[UCHAIN_OBS_ACTIVE] > 0.0f ? drift : 0.0f;",
            "    }",
        ]
    if schedule["momentum"]:
        lines.append(f"    speed = speed + {c_float(schedule['momentum'])} "
                     "* observation[UCHAIN_OBS_LAST_COMMAND] * UCHAIN_MAX_SPEED_MPS;")
    if "drift_gain" in schedule:
        lines.append("    speed = speed + state->policy_drift_mps;")
    lines += ["    mean = speed / UCHAIN_MAX_SPEED_MPS;",
              "    mean = mean < -1.0f ? -1.0f : (mean > 1.0f ? 1.0f : mean);",
              "  }", ""]
    return "\n".join(lines)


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
        doc.append(f" *   {k:2d} {name}: {meaning}\n")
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
        policy_source = _template("c", "uchain_policy_law.c").substitute(policy_name=policy.name)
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
    return json.dumps(manifest, indent=2) + "\n"


def _c_files(policy: Policy, params: RadioParams) -> dict[str, str]:
    files = portable_sources(policy, params)
    files["uchain_host_harness.c"] = _harness_source()
    files["Makefile"] = _template("c", "Makefile").template
    files["README.md"] = _template("c", "README.md").substitute(
        policy_name=policy.name, radio_name=params.name
    )
    files["manifest.json"] = _manifest(policy, params, "c")
    return files


def _app_files(policy: Policy, params: RadioParams) -> dict[str, str]:
    sources = portable_sources(policy, params, runtime_thresholds=True)
    files = {f"src/{name}": text for name, text in sources.items()}
    for name in ("Makefile", "Kbuild", "app-config", "src/Kbuild", "src/uchain_app.c"):
        files[name] = _template("crazyflie_app", name).template
    files["README.md"] = _template("crazyflie_app", "README.md").substitute(
        policy_name=policy.name, radio_name=params.name
    )
    files["manifest.json"] = _manifest(policy, params, "crazyflie-app")
    return files


def onnx_model(mlp: MLPPolicy, params: RadioParams | None = None):
    """The network as an ONNX ModelProto: obs (N, OBS_SIZE) float32 -> action (N, 1).

    The graph is :meth:`MLPPolicy.act`: the base-margin lean if the schedule has one,
    normalisation, the layers, the clip to [-1, 1], the action schedule if the network has
    one (it reads ``params``' top speed, settle time scale and s_min), times the ``active``
    field. A schedule with a drift
    integral adds an input ``drift`` (N, 1) and an output ``drift_next`` (N, 1): the
    integral before and after the step, which the caller carries from step to step.
    """
    from onnx import TensorProto, helper, numpy_helper

    def const(name: str, value) -> None:
        inits.append(numpy_helper.from_array(np.asarray(value), name))

    inits: list = []
    const("obs_mean", mlp.obs_mean.astype(np.float32))
    const("obs_inv_std", normalisation_inv_std(mlp))
    const("obs_clip_low", np.float32(-mlp.obs_clip))
    const("obs_clip_high", np.float32(mlp.obs_clip))
    const("action_low", np.float32(-1.0))
    const("action_high", np.float32(1.0))
    const("active_index", np.array([OBS_INDEX["active"]], np.int64))
    const("zero", np.float32(0.0))
    nodes = [
        helper.make_node("Sub", ["obs", "obs_mean"], ["centred"]),
        helper.make_node("Mul", ["centred", "obs_inv_std"], ["scaled"]),
        helper.make_node("Clip", ["scaled", "obs_clip_low", "obs_clip_high"], ["x0"]),
    ]
    x = "x0"
    for k, (weight, bias, activation) in enumerate(mlp.layers):
        const(f"layer_{k}_weight_t", weight.T.astype(np.float32))
        const(f"layer_{k}_bias", bias.astype(np.float32))
        nodes.append(helper.make_node("Gemm", [x, f"layer_{k}_weight_t", f"layer_{k}_bias"], [f"z{k}"]))
        x = f"z{k}"
        if activation == "tanh":
            nodes.append(helper.make_node("Tanh", [x], [f"x{k + 1}"]))
            x = f"x{k + 1}"
    nodes.append(helper.make_node("Clip", [x, "action_low", "action_high"], ["clipped"]))
    if mlp.schedule is not None:
        if params is None:
            raise ExportError(f"{mlp.name}: a network with an action schedule needs the radio preset")
        nodes[-1].output[:] = ["clipped_net"]  # the schedule's input; its result is "clipped"
        nodes += _schedule_onnx(mlp.schedule, params, const, helper)
    nodes += [
        helper.make_node("Gather", ["obs", "active_index"], ["active"], axis=1),
        helper.make_node("Greater", ["active", "zero"], ["is_active"]),
        helper.make_node("Cast", ["is_active"], ["active_gate"], to=TensorProto.FLOAT),
        helper.make_node("Mul", ["clipped", "active_gate"], ["action"]),
    ]
    inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", OBS_SIZE])]
    outputs = [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 1])]
    if mlp.schedule is not None and "base_lean_db" in mlp.schedule:
        for node in nodes:  # every step reads the leaned observation
            node.input[:] = ["obs_leaned" if name == "obs" else name for name in node.input]
        nodes = _lean_onnx(mlp.schedule, params, const, helper) + nodes
    drift = mlp.schedule is not None and "drift_gain" in mlp.schedule
    if drift:  # the schedule's drift integral: state in, state out
        inputs.append(helper.make_tensor_value_info("drift", TensorProto.FLOAT, ["batch", 1]))
        outputs.append(helper.make_tensor_value_info("drift_next", TensorProto.FLOAT, ["batch", 1]))
    graph = helper.make_graph(nodes, "uchain_relay_policy", inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
                              producer_name="uchain-marl")
    model.doc_string = (f"{mlp.name}: relay observation (layout v{OBS_LAYOUT_VERSION}) -> "
                        "action in [-1, 1] (0 when not active)")
    if drift:
        model.doc_string += ("; the schedule's drift integral (m/s) is state: feed each relay's "
                             "drift_next back as its drift on the next step, 0 at the start")
    return model


def _lean_onnx(schedule: dict, params: RadioParams, const, helper) -> list:
    """MLPPolicy's step 0 (policies.learned.leaned_observation) as ONNX nodes, from ``obs`` to
    ``obs_leaned``."""
    from onnx import TensorProto

    band = schedule["base_lean_band_db"]
    for field in ("back_filtered", "back_is_base", "back_filtered_valid", "back_raw_valid"):
        const(f"lean_{field}_index", np.array([OBS_INDEX[field]], np.int64))
    const("lean_rssi_scale", np.float32(RSSI_SCALE_DB))
    const("lean_rssi_center", np.float32(RSSI_CENTER_DB))
    const("lean_band_low", np.float32(params.rssi_takeoff_db - band))
    const("lean_band", np.float32(band))
    const("lean_one", np.float32(1.0))
    const("lean_half", np.float32(0.5))
    const("lean_size", np.float32(schedule["base_lean_db"] / RSSI_SCALE_DB))
    direction = np.zeros((1, OBS_SIZE), np.float32)
    direction[0, [OBS_INDEX[name] for name in LEAN_RAISED]] = 1.0
    direction[0, [OBS_INDEX[name] for name in LEAN_LOWERED]] = -1.0
    raw = np.zeros((1, OBS_SIZE), np.float32)
    raw[0, OBS_INDEX["back_raw"]] = 1.0
    const("lean_direction", direction)
    const("lean_raw_direction", raw)

    def flag(field: str) -> list:
        return [helper.make_node("Gather", ["obs", f"lean_{field}_index"], [f"lean_{field}"], axis=1),
                helper.make_node("Greater", [f"lean_{field}", "lean_half"], [f"lean_{field}_set"])]

    return [
        helper.make_node("Gather", ["obs", "lean_back_filtered_index"], ["lean_back_scaled"], axis=1),
        helper.make_node("Mul", ["lean_back_scaled", "lean_rssi_scale"], ["lean_back_spread"]),
        helper.make_node("Add", ["lean_back_spread", "lean_rssi_center"], ["lean_back_db"]),
        helper.make_node("Sub", ["lean_back_db", "lean_band_low"], ["lean_over"]),
        helper.make_node("Div", ["lean_over", "lean_band"], ["lean_ramp_raw"]),
        helper.make_node("Clip", ["lean_ramp_raw", "zero", "lean_one"], ["lean_ramp"]),
        helper.make_node("Mul", ["lean_size", "lean_ramp"], ["lean_full"]),
        *flag("back_is_base"), *flag("back_filtered_valid"), *flag("back_raw_valid"),
        helper.make_node("Gather", ["obs", "active_index"], ["lean_active"], axis=1),
        helper.make_node("Greater", ["lean_active", "zero"], ["lean_active_set"]),
        helper.make_node("And", ["lean_back_is_base_set", "lean_back_filtered_valid_set"],
                         ["lean_next_to_base"]),
        helper.make_node("And", ["lean_next_to_base", "lean_active_set"], ["leaning"]),
        helper.make_node("Where", ["leaning", "lean_full", "zero"], ["lean_shift"]),
        helper.make_node("Mul", ["lean_shift", "lean_direction"], ["lean_fields"]),
        helper.make_node("Cast", ["lean_back_raw_valid_set"], ["lean_raw_gate"], to=TensorProto.FLOAT),
        helper.make_node("Mul", ["lean_shift", "lean_raw_gate"], ["lean_raw_shift"]),
        helper.make_node("Mul", ["lean_raw_shift", "lean_raw_direction"], ["lean_raw_field"]),
        helper.make_node("Add", ["obs", "lean_fields"], ["obs_lean_partial"]),
        helper.make_node("Add", ["obs_lean_partial", "lean_raw_field"], ["obs_leaned"]),
    ]


def _schedule_onnx(schedule: dict, params: RadioParams, const, helper) -> list:
    """MLPPolicy's step 4 as ONNX nodes, from ``clipped_net`` to ``clipped``."""
    top = np.float32(params.max_speed_mps)
    const("top_speed", top)
    nodes = [helper.make_node("Mul", ["clipped_net", "top_speed"], ["speed0"])]
    speed = "speed0"
    if schedule["anneal_s"] is not None:
        const("settled_index", np.array([OBS_INDEX["settled"]], np.int64))
        const("settled_max", np.float32(SETTLED_MAX_F32))
        const("one", np.float32(1.0))
        const("settle_scale", np.float32(params.settle_time_scale_s))
        const("anneal_s", np.float32(schedule["anneal_s"]))
        nodes += [
            helper.make_node("Gather", ["obs", "settled_index"], ["settled_raw"], axis=1),
            helper.make_node("Clip", ["settled_raw", "zero", "settled_max"], ["settled"]),
            helper.make_node("Sub", ["one", "settled"], ["unsettled"]),
            helper.make_node("Div", ["settled", "unsettled"], ["settled_ratio"]),
            helper.make_node("Mul", ["settled_ratio", "settle_scale"], ["settled_s"]),
        ]
        settled_s = "settled_s"
        if schedule.get("reset_db") is not None:
            for name in ("front_filtered", "back_filtered", "front_filtered_valid", "back_filtered_valid"):
                const(f"{name}_index", np.array([OBS_INDEX[name]], np.int64))
            const("rssi_scale_db", np.float32(RSSI_SCALE_DB))
            const("reset_db", np.float32(schedule["reset_db"]))
            nodes += [
                helper.make_node("Gather", ["obs", "front_filtered_index"], ["front_filtered"], axis=1),
                helper.make_node("Gather", ["obs", "back_filtered_index"], ["back_filtered"], axis=1),
                helper.make_node("Sub", ["front_filtered", "back_filtered"], ["filtered_difference"]),
                helper.make_node("Mul", ["filtered_difference", "rssi_scale_db"], ["spread_signed"]),
                helper.make_node("Abs", ["spread_signed"], ["spread"]),
                helper.make_node("Greater", ["spread", "reset_db"], ["pulled_apart"]),
                helper.make_node("Gather", ["obs", "front_filtered_valid_index"], ["front_valid_field"],
                                 axis=1),
                helper.make_node("Gather", ["obs", "back_filtered_valid_index"], ["back_valid_field"],
                                 axis=1),
                helper.make_node("Greater", ["front_valid_field", "zero"], ["front_valid"]),
                helper.make_node("Greater", ["back_valid_field", "zero"], ["back_valid"]),
                helper.make_node("And", ["front_valid", "back_valid"], ["both_valid"]),
                helper.make_node("And", ["both_valid", "pulled_apart"], ["reset"]),
                helper.make_node("Where", ["reset", "zero", "settled_s"], ["settled_s_reset"]),
            ]
            settled_s = "settled_s_reset"
        nodes += [
            helper.make_node("Div", [settled_s, "anneal_s"], ["anneal_ratio"]),
            helper.make_node("Add", ["one", "anneal_ratio"], ["anneal_divisor"]),
            helper.make_node("Div", [speed, "anneal_divisor"], ["speed1"]),
        ]
        speed = "speed1"
    if "drift_gain" in schedule:
        const("sway_index", np.array([OBS_INDEX["sway"]], np.int64))
        const("drift_active_index", np.array([OBS_INDEX["active"]], np.int64))
        const("top_speed_squared", np.float32(top * top))
        const("drift_sway_ms2", np.float32(schedule["drift_sway_mps"] ** 2))
        const("drift_gain", np.float32(schedule["drift_gain"]))
        const("drift_leak", np.float32(schedule["drift_leak"]))
        const("drift_low", np.float32(-schedule["drift_max_mps"]))
        const("drift_high", np.float32(schedule["drift_max_mps"]))
        const("drift_zero", np.zeros((1, 1), np.float32))
        nodes += [
            helper.make_node("Gather", ["obs", "sway_index"], ["sway_field"], axis=1),
            helper.make_node("Mul", ["sway_field", "top_speed_squared"], ["sway_ms2"]),
            helper.make_node("Greater", ["sway_ms2", "drift_sway_ms2"], ["swaying"]),
            helper.make_node("Mul", ["drift_gain", speed], ["drift_step"]),
            helper.make_node("Add", ["drift", "drift_step"], ["drift_grown"]),
            helper.make_node("Mul", ["drift_leak", "drift"], ["drift_decayed"]),
            helper.make_node("Where", ["swaying", "drift_grown", "drift_decayed"], ["drift_raw"]),
            helper.make_node("Clip", ["drift_raw", "drift_low", "drift_high"], ["drift_clipped"]),
            helper.make_node("Gather", ["obs", "drift_active_index"], ["drift_active_field"], axis=1),
            helper.make_node("Greater", ["drift_active_field", "zero"], ["drift_active"]),
            helper.make_node("Where", ["drift_active", "drift_clipped", "drift_zero"], ["drift_next"]),
        ]
    if schedule["momentum"]:
        const("last_index", np.array([OBS_INDEX["last_command"]], np.int64))
        const("momentum", np.float32(schedule["momentum"]))
        nodes += [
            helper.make_node("Gather", ["obs", "last_index"], ["last_command"], axis=1),
            helper.make_node("Mul", ["momentum", "last_command"], ["push_fraction"]),
            helper.make_node("Mul", ["push_fraction", "top_speed"], ["push"]),
            helper.make_node("Add", [speed, "push"], ["speed2"]),
        ]
        speed = "speed2"
    if "drift_gain" in schedule:
        nodes.append(helper.make_node("Add", [speed, "drift_next"], ["speed3"]))
        speed = "speed3"
    nodes += [helper.make_node("Div", [speed, "top_speed"], ["scheduled_action"]),
              helper.make_node("Clip", ["scheduled_action", "action_low", "action_high"], ["clipped"])]
    return nodes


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
    files = builders[fmt](pol, params)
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
