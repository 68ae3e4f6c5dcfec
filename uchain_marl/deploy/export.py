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

Learned policies are multilayer perceptrons (:class:`MLPSpec`): dense layers
with tanh between them, a linear output, observation normalisation
``(obs - mean) / sqrt(var + eps)`` clipped to ``+-obs_clip``, the action
clipped to [-1, 1]. Until the learned-policy file format exists, an MLP is
read from an ``.npz`` file written by :meth:`MLPSpec.save` (no pickles).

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
import zipfile
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from string import Template

import numpy as np

from ..errors import UChainError
from ..policies.base import Policy
from ..policies.registry import make_policy
from ..policies.uchain import FirmwarePolicy, UChainPolicy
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
)
from ..sim.radio import RadioParams, radio_preset
from .onboard import INPUT_FIELDS, INPUT_SIZE, link_timeout_steps

FORMATS = ("onnx", "c", "crazyflie-app")
#: the preset exports fly under unless told otherwise: the Crazyflie firmware's
DEFAULT_RADIO = "firmware"
#: VecNormalize's defaults (stable-baselines3): the usual source of learned policies
DEFAULT_OBS_CLIP = 10.0
DEFAULT_OBS_EPSILON = 1e-8
#: ONNX opset of the exported graph (onnxruntime >= 1.17 runs it)
ONNX_OPSET = 17
#: the RadioParams fields the onboard step reads, emitted as UCHAIN_<NAME> in the C header
ONBOARD_PARAMS = (
    "control_dt_s", "rssi_lost_db", "rssi_takeoff_db", "rssi_too_close_db", "link_timeout_s",
    "kalman_a_db_per_m", "kalman_q_db2", "kalman_r_db2", "kalman_p0_db2", "max_speed_mps",
    "rollback_speed_mps", "push_speed_mps", "lipschitz_k_db_per_m",
)
#: of those, the ones the Crazyflie app lets the host tune as firmware parameters
TUNABLE_PARAMS = ("rssi_lost_db", "rssi_takeoff_db", "rssi_too_close_db", "rollback_speed_mps",
                  "push_speed_mps")


class ExportError(UChainError):
    """A policy, format or output folder the export cannot use."""


# ------------------------------------------------------------------ learned MLP
@dataclass
class MLPSpec:
    """A learned relay network: ``layers`` of (weight (out, in), bias (out,)).

    The input is the observation (OBS_SIZE,), the output one action. Hidden
    layers use tanh; ``obs_mean`` / ``obs_var`` of None mean no normalisation.
    """

    layers: list[tuple[np.ndarray, np.ndarray]]
    obs_mean: np.ndarray | None = None
    obs_var: np.ndarray | None = None
    obs_clip: float = DEFAULT_OBS_CLIP
    obs_epsilon: float = DEFAULT_OBS_EPSILON
    name: str = "mlp"
    #: the radio preset the policy was trained under (None: unknown)
    radio: str | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Shapes chain from OBS_SIZE to 1 and every number is finite; else ExportError."""
        if not self.layers:
            raise ExportError(f"{self.name}: the network has no layers")
        width = OBS_SIZE
        checked = []
        for k, layer in enumerate(self.layers):
            if len(layer) != 2:
                raise ExportError(f"{self.name}: layer {k}: expected (weight, bias)")
            weight = np.asarray(layer[0], dtype=np.float64)
            bias = np.asarray(layer[1], dtype=np.float64)
            if weight.ndim != 2 or weight.shape[1] != width:
                raise ExportError(
                    f"{self.name}: layer {k}: weight shape {weight.shape}, expected (n, {width})"
                )
            if bias.shape != (weight.shape[0],):
                raise ExportError(
                    f"{self.name}: layer {k}: bias shape {bias.shape}, expected ({weight.shape[0]},)"
                )
            if not (np.isfinite(weight).all() and np.isfinite(bias).all()):
                raise ExportError(f"{self.name}: layer {k}: weights contain NaN or infinite values")
            checked.append((weight, bias))
            width = weight.shape[0]
        if width != 1:
            raise ExportError(f"{self.name}: the last layer has {width} outputs, expected 1 action")
        self.layers = checked
        if (self.obs_mean is None) != (self.obs_var is None):
            raise ExportError(f"{self.name}: give both obs_mean and obs_var, or neither")
        if self.obs_mean is not None:
            self.obs_mean = np.asarray(self.obs_mean, dtype=np.float64)
            self.obs_var = np.asarray(self.obs_var, dtype=np.float64)
            for label, arr in (("obs_mean", self.obs_mean), ("obs_var", self.obs_var)):
                if arr.shape != (OBS_SIZE,):
                    raise ExportError(f"{self.name}: {label} shape {arr.shape}, expected ({OBS_SIZE},)")
                if not np.isfinite(arr).all():
                    raise ExportError(f"{self.name}: {label} contains NaN or infinite values")
            if np.any(self.obs_var < 0):
                raise ExportError(f"{self.name}: obs_var has negative entries")
        if not (np.isfinite(self.obs_clip) and self.obs_clip > 0):
            raise ExportError(f"{self.name}: obs_clip must be > 0, got {self.obs_clip}")
        if not (np.isfinite(self.obs_epsilon) and self.obs_epsilon >= 0):
            raise ExportError(f"{self.name}: obs_epsilon must be >= 0, got {self.obs_epsilon}")

    @property
    def normalised(self) -> bool:
        return self.obs_mean is not None

    def normalisation(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(mean, 1 / std, clip); identity and the observation bound when not normalised."""
        if not self.normalised:
            return np.zeros(OBS_SIZE), np.ones(OBS_SIZE), OBS_HIGH
        return self.obs_mean, 1.0 / np.sqrt(self.obs_var + self.obs_epsilon), float(self.obs_clip)

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """Actions (...,) in [-1, 1] for observations (..., OBS_SIZE), in float64."""
        mean, inv_std, clip = self.normalisation()
        h = np.clip((np.asarray(obs, dtype=np.float64) - mean) * inv_std, -clip, clip)
        for k, (weight, bias) in enumerate(self.layers):
            h = h @ weight.T + bias
            if k < len(self.layers) - 1:
                h = np.tanh(h)
        return np.clip(h[..., 0], -1.0, 1.0)

    @classmethod
    def random(cls, rng: np.random.Generator, hidden: tuple[int, ...] = (64, 64),
               normalised: bool = True) -> MLPSpec:
        """A randomly initialised network (tests and benchmarks)."""
        widths = (OBS_SIZE, *hidden, 1)
        layers = [
            (rng.normal(0.0, 1.0 / np.sqrt(n_in), (n_out, n_in)), rng.normal(0.0, 0.1, n_out))
            for n_in, n_out in zip(widths[:-1], widths[1:], strict=True)
        ]
        mean = rng.normal(0.0, 0.5, OBS_SIZE) if normalised else None
        var = rng.uniform(0.2, 2.0, OBS_SIZE) if normalised else None
        return cls(layers, mean, var, name="random-mlp")

    def save(self, path: str | Path) -> None:
        """An ``.npz`` of plain arrays (``layer_K_weight``, ``layer_K_bias``, ...)."""
        arrays: dict[str, np.ndarray] = {}
        for k, (weight, bias) in enumerate(self.layers):
            arrays[f"layer_{k}_weight"] = weight
            arrays[f"layer_{k}_bias"] = bias
        if self.normalised:
            arrays["obs_mean"], arrays["obs_var"] = self.obs_mean, self.obs_var
        header = {"name": self.name, "radio": self.radio, "obs_clip": self.obs_clip,
                  "obs_epsilon": self.obs_epsilon, "observation": layout_description(),
                  "meta": self.meta}
        arrays["header_json"] = np.array(json.dumps(header))
        np.savez(path, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> MLPSpec:
        """Read :meth:`save`'s format; any problem is an ExportError naming the file."""
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise ExportError(f"{path}: not a readable policy file ({exc})") from None
        try:
            header = json.loads(str(arrays.pop("header_json")))
        except (KeyError, json.JSONDecodeError):
            raise ExportError(f"{path}: no valid header_json in the policy file") from None
        layout = header.get("observation", {})
        if layout.get("version") != OBS_LAYOUT_VERSION or layout.get("size") != OBS_SIZE:
            raise ExportError(
                f"{path}: observation layout {layout.get('version')} (size {layout.get('size')}), "
                f"this toolkit uses {OBS_LAYOUT_VERSION} (size {OBS_SIZE})"
            )
        n_layers = sum(1 for key in arrays if key.endswith("_weight"))
        try:
            layers = [(arrays[f"layer_{k}_weight"], arrays[f"layer_{k}_bias"]) for k in range(n_layers)]
        except KeyError as exc:
            raise ExportError(f"{path}: missing array {exc.args[0]}") from None
        return cls(layers, arrays.get("obs_mean"), arrays.get("obs_var"),
                   float(header.get("obs_clip", DEFAULT_OBS_CLIP)),
                   float(header.get("obs_epsilon", DEFAULT_OBS_EPSILON)),
                   name=str(header.get("name", Path(path).stem)), radio=header.get("radio"),
                   meta=dict(header.get("meta", {})))


class MLPPolicy(Policy):
    """An :class:`MLPSpec` as a batched Policy (numpy, float64)."""

    def __init__(self, spec: MLPSpec):
        self.spec = spec
        self.name = spec.name

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.spec.forward(obs)

    def describe(self) -> dict:
        widths = [w.shape[0] for w, _ in self.spec.layers]
        return {"name": self.name, "kind": "mlp", "widths": widths, "normalised": self.spec.normalised}


# ----------------------------------------------------------------- resolution
def resolve_policy(spec: str | Policy | MLPSpec) -> Policy:
    """A policy name, a policy file path, a Policy or an MLPSpec -> a Policy to export."""
    if isinstance(spec, MLPSpec):
        return MLPPolicy(spec)
    if isinstance(spec, Policy):
        return spec
    path = Path(spec)
    if path.suffix == ".npz":
        if not path.exists():
            raise ExportError(f"{spec}: no such policy file")
        return MLPPolicy(MLPSpec.load(path))
    try:
        return make_policy(spec)
    except ValueError as exc:
        raise ExportError(str(exc)) from None


def mlp_of(policy: Policy) -> MLPSpec | None:
    """The network behind a learned policy (None for the analytic ones)."""
    if isinstance(policy, MLPPolicy):
        return policy.spec
    return None


def _check_exportable(policy: Policy) -> None:
    if isinstance(policy, UChainPolicy | FirmwarePolicy) or mlp_of(policy) is not None:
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
        spec = mlp.radio if mlp is not None and mlp.radio else DEFAULT_RADIO
    if spec.endswith(".json"):
        try:
            spec = json.loads(Path(spec).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ExportError(f"{spec}: not a readable radio JSON file ({exc})") from None
    try:
        return radio_preset(spec)
    except ValueError as exc:
        raise ExportError(str(exc)) from None


# ------------------------------------------------------------------ rendering
def _template(*parts: str) -> Template:
    return Template(resources.files(__package__).joinpath("templates", *parts).read_text())


def c_float(value: float) -> str:
    """A float32 C literal that reads back as the same float32."""
    text = repr(float(np.float32(value)))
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
        widths = [w.shape[0] for w, _ in mlp.layers]
        return (f"#define UCHAIN_POLICY_MLP 1\n"
                f"/* layer widths after the observation: {widths} */\n")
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


def _mlp_source(policy: Policy, mlp: MLPSpec) -> str:
    mean, inv_std, clip = mlp.normalisation()
    arrays, calls = [], []
    buffers = ("a", "b")
    for k, (weight, bias) in enumerate(mlp.layers):
        n_out, n_in = weight.shape
        arrays.append(f"static const float layer_{k}_weight[{n_out * n_in}] = {{{_c_array(weight)}}};\n")
        arrays.append(f"static const float layer_{k}_bias[{n_out}] = {{{_c_array(bias)}}};\n")
        last = k == len(mlp.layers) - 1
        src, dst = buffers[k % 2], buffers[(k + 1) % 2]
        calls.append(f"  dense(layer_{k}_weight, layer_{k}_bias, {n_out}, {n_in}, {src}, {dst}, "
                     f"{0 if last else 1});")
    calls.append(f"  action = {buffers[len(mlp.layers) % 2]}[0];")
    widths = [OBS_SIZE] + [w.shape[0] for w, _ in mlp.layers]
    return _template("c", "uchain_policy_mlp.c").substitute(
        policy_name=policy.name, n_layers=len(mlp.layers), obs_clip=c_float(clip),
        max_width=max(widths), obs_mean=_c_array(mean), obs_inv_std=_c_array(inv_std),
        layer_arrays="".join(arrays), layer_calls="\n".join(calls),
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


def onnx_model(mlp: MLPSpec):
    """The network as an ONNX ModelProto: obs (N, OBS_SIZE) float32 -> action (N, 1)."""
    from onnx import TensorProto, helper, numpy_helper

    mean, inv_std, clip = mlp.normalisation()
    inits = [
        numpy_helper.from_array(mean.astype(np.float32), "obs_mean"),
        numpy_helper.from_array(inv_std.astype(np.float32), "obs_inv_std"),
        numpy_helper.from_array(np.array(-clip, np.float32), "obs_clip_low"),
        numpy_helper.from_array(np.array(clip, np.float32), "obs_clip_high"),
        numpy_helper.from_array(np.array(-1.0, np.float32), "action_low"),
        numpy_helper.from_array(np.array(1.0, np.float32), "action_high"),
    ]
    nodes = [
        helper.make_node("Sub", ["obs", "obs_mean"], ["centred"]),
        helper.make_node("Mul", ["centred", "obs_inv_std"], ["scaled"]),
        helper.make_node("Clip", ["scaled", "obs_clip_low", "obs_clip_high"], ["h0"]),
    ]
    h = "h0"
    for k, (weight, bias) in enumerate(mlp.layers):
        inits.append(numpy_helper.from_array(weight.T.astype(np.float32), f"layer_{k}_weight_t"))
        inits.append(numpy_helper.from_array(bias.astype(np.float32), f"layer_{k}_bias"))
        nodes.append(helper.make_node("Gemm", [h, f"layer_{k}_weight_t", f"layer_{k}_bias"], [f"z{k}"]))
        if k < len(mlp.layers) - 1:
            nodes.append(helper.make_node("Tanh", [f"z{k}"], [f"h{k + 1}"]))
            h = f"h{k + 1}"
    nodes.append(helper.make_node("Clip", [f"z{len(mlp.layers) - 1}", "action_low", "action_high"],
                                  ["action"]))
    graph = helper.make_graph(
        nodes, "uchain_relay_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", OBS_SIZE])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 1])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
                              producer_name="uchain-marl")
    model.doc_string = f"{mlp.name}: relay observation (layout v{OBS_LAYOUT_VERSION}) -> action in [-1, 1]"
    return model


def _onnx_files(policy: Policy, params: RadioParams) -> dict[str, str | bytes]:
    mlp = mlp_of(policy)
    if mlp is None:
        raise ExportError(
            f"{policy.name}: an analytic policy has no network to export as onnx; "
            "use --format c or crazyflie-app"
        )
    import onnx

    model = onnx_model(mlp)
    onnx.checker.check_model(model)
    return {"policy.onnx": model.SerializeToString(), "manifest.json": _manifest(policy, params, "onnx")}


# -------------------------------------------------------------------- writing
def _write_atomically(files: dict[str, str | bytes], out: Path, force: bool) -> None:
    """Write into a temporary sibling folder, then rename it to ``out``."""
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not force:
        raise ExportError(f"{out}: folder exists and is not empty (use --force to replace it)")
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
            retired = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            out.rename(retired / out.name)
            staging.rename(out)
            shutil.rmtree(retired, ignore_errors=True)
        else:
            staging.rename(out)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def export_policy(policy: str | Policy | MLPSpec, fmt: str, out: str | Path,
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
