"""Learned relay policies: a small MLP in a file that loads without unpickling.

File format (``FORMAT_NAME`` version ``FORMAT_VERSION``): two files side by
side, ``NAME.json`` (the description) and ``NAME.npz`` (the weights, plain
float32 arrays read with ``allow_pickle=False``). ``load_policy`` takes either
path, or a folder holding ``policy.json``.

``NAME.json``::

    {
      "format": "uchain-mlp", "format_version": 1,
      "name": "ppo",
      "weights": "NAME.npz",                       # relative to the JSON file
      "observation_layout": {...},                 # observation.layout_description()
      "normalisation": {"mean": [...], "var": [...], "epsilon": 1e-8, "clip": 10.0},
      "layers": [{"weight": "w0", "bias": "b0", "activation": "tanh"}, ...,
                 {"weight": "wK", "bias": "bK", "activation": "linear"}],
      "action": "clip(mean, -1, 1) * active",
      "schedule": {"momentum": 0.5, "anneal_s": 3.0},   # optional, steps 0 and 4 (uchain_marl.schedule)
      "training": {...}                            # free-form provenance
    }

Evaluation of one observation ``obs`` (OBS_SIZE,), in float32:

0. with a ``schedule`` (an :class:`~uchain_marl.schedule.ActionSchedule`, a policy
   trained with ``TrainConfig.action_schedule``), the observation goes through its
   observation stages (the base-margin lean: the relay next to the base reads its
   back link worse near s_min); every later step reads the result;
1. ``x = clip((obs - mean) / sqrt(var + epsilon), -clip, clip)``
   (stable-baselines3's VecNormalize);
2. for every layer: ``x = activation(W @ x + b)`` with ``W`` of shape
   (out, in) (torch's ``Linear`` convention), ``tanh`` or ``linear``;
3. the last layer has one output, the mean of the Gaussian policy; the
   deterministic action is ``clip(mean, -1, 1)``, times the ``active`` field
   (a relay on the ground or gone commands nothing);
4. with a ``schedule`` (the ``action`` then reads ``SCHEDULED_ACTION_RULE``): the
   action as a speed, ``clip(mean, -1, 1) x top speed``, goes through the
   schedule's gain stages (the annealed gain) and term stages (momentum, the
   drift integral), then back to [-1, 1]
   (:meth:`~uchain_marl.schedule.ActionSchedule.action`). It reads the radio preset
   the policy is bound to (top speed, settle time scale, s_min). The per-relay
   state of its stateful stages (the drift integral) is the policy's only memory,
   cleared by ``reset``.

A description whose observation layout differs from this build's, a missing
or corrupt file, or arrays of the wrong shapes raise :class:`PolicyError`
naming what differs. One difference loads: a file saved under an older layout
that this build's only extends at the end (layout 3 before ``sway``); its
network gets zero weights for the new fields, so it acts as it did.
"""

from __future__ import annotations

import json
import zipfile
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .. import limits
from ..io import open_atomic, write_json_atomic
from ..schedule import ActionSchedule, ScheduleError
from ..sim.observation import OBS_INDEX, OBS_SIZE, layout_description
from .base import Policy, PolicyError

FORMAT_NAME = "uchain-mlp"
FORMAT_VERSION = 1
ACTIVATIONS = ("tanh", "linear")
ACTION_RULE = "clip(mean, -1, 1) * active"
SCHEDULED_ACTION_RULE = "clip(schedule(clip(mean, -1, 1) * top_speed) / top_speed, -1, 1) * active"
#: the shipped policy, in uchain_marl/policies/data/
SHIPPED_NAME = "ppo"
#: the keys of one layer and of the normalisation in a description
LAYER_KEYS = {"weight", "bias", "activation"}
NORMALISATION_KEYS = {"mean", "var", "epsilon", "clip"}
#: the normalisation's epsilon and clip when a description gives none (VecNormalize's)
DEFAULT_EPSILON = 1e-8
DEFAULT_CLIP = 10.0
#: bytes per value the weights may use (float32, float64)
WEIGHT_ITEMSIZES = (4, 8)
#: the most bytes an npy header takes (format 2.0 headers may be longer than 1.0's 64 KiB)
MAX_MEMBER_HEADER_BYTES = 2**16


class MLPPolicy(Policy):
    """A deterministic MLP relay policy (see the module docstring)."""

    base_signal = "filtered"

    def __init__(
        self,
        layers: list[tuple[np.ndarray, np.ndarray, str]],
        obs_mean: np.ndarray,
        obs_var: np.ndarray,
        obs_epsilon: float = DEFAULT_EPSILON,
        obs_clip: float = DEFAULT_CLIP,
        name: str = "mlp",
        training: dict | None = None,
        schedule: ActionSchedule | None = None,
    ):
        self.name = name
        self.schedule = schedule if schedule is not None else ActionSchedule()
        self.layers = [(np.asarray(w, np.float32), np.asarray(b, np.float32), act)
                       for w, b, act in layers]
        self.obs_mean = np.asarray(obs_mean, np.float32)
        self.obs_var = np.asarray(obs_var, np.float32)
        self.obs_epsilon = float(obs_epsilon)
        self.obs_clip = float(obs_clip)
        self.training = dict(training or {})
        self._check()
        self._inv_std = (1.0 / np.sqrt(self.obs_var + np.float32(self.obs_epsilon))).astype(np.float32)

    @property
    def schedule(self) -> ActionSchedule:
        """The action schedule around the network (no stages: none)."""
        return self._schedule

    @schedule.setter
    def schedule(self, schedule: ActionSchedule) -> None:
        self._schedule = schedule
        #: the schedule's per-relay state (ActionSchedule.initial_state; None: not started)
        self._state: dict[str, np.ndarray] | None = None

    def _check(self) -> None:
        if self.obs_mean.shape != (OBS_SIZE,) or self.obs_var.shape != (OBS_SIZE,):
            raise PolicyError(f"{self.name}: normalisation: expected mean and var of size {OBS_SIZE}, "
                              f"got {self.obs_mean.shape} and {self.obs_var.shape}")
        if not (np.all(np.isfinite(self.obs_mean)) and np.all(np.isfinite(self.obs_var))
                and np.all(self.obs_var >= 0)):
            raise PolicyError(f"{self.name}: normalisation: mean/var must be finite, var >= 0")
        if not (np.isfinite(self.obs_epsilon) and self.obs_epsilon >= 0
                and np.all(self.obs_var + np.float32(self.obs_epsilon) > 0)):
            raise PolicyError(f"{self.name}: normalisation.epsilon: must be finite, >= 0, with "
                              f"var + epsilon > 0, got {self.obs_epsilon!r}")
        if not (np.isfinite(self.obs_clip) and self.obs_clip > 0):
            raise PolicyError(f"{self.name}: normalisation.clip: must be finite and > 0, "
                              f"got {self.obs_clip!r}")
        if not self.layers:
            raise PolicyError(f"{self.name}: layers: needs at least one layer")
        width = OBS_SIZE
        for k, (w, b, act) in enumerate(self.layers):
            if act not in ACTIVATIONS:
                raise PolicyError(f"{self.name}: layers[{k}].activation: must be one of "
                                  f"{ACTIVATIONS}, got {act!r}")
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise PolicyError(f"{self.name}: layers[{k}]: expected a weight (out, {width}) and a "
                                  f"bias (out,), got {w.shape} and {b.shape}")
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise PolicyError(f"{self.name}: layers[{k}]: weights contain NaN or infinity")
            width = w.shape[0]
        if width != 1:
            raise PolicyError(f"{self.name}: the last layer must have one output, got {width}")

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        """The Gaussian mean (...,) before clipping."""
        x = np.asarray(obs, np.float32)
        if x.shape[-1] != OBS_SIZE:
            raise ValueError(f"observations: expected a last axis of {OBS_SIZE}, got {x.shape}")
        x = np.clip((x - self.obs_mean) * self._inv_std, -self.obs_clip, self.obs_clip)
        for w, b, act in self.layers:
            x = x @ w.T + b
            if act == "tanh":
                x = np.tanh(x)
        return x[..., 0]

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        params = getattr(self, "params", None)
        if self.schedule:
            if params is None:
                raise PolicyError(f"{self.name}: a scheduled policy reads its radio preset: bind() it first")
            obs = self.schedule.observe(obs, params)
        action = np.clip(self.mean_action(obs), -1.0, 1.0)
        if self.schedule:
            if self._state is None or any(v.shape != action.shape for v in self._state.values()):
                self._state = self.schedule.initial_state(action.shape)
            action = self.schedule.action(action, obs, params, self._state)
        return (action * (obs[..., OBS_INDEX["active"]] > 0)).astype(float)

    def reset(self, batch_shape: tuple[int, ...] | None = None, mask: np.ndarray | None = None) -> None:
        """Clear the schedule's state (all relays, or where ``mask`` is true)."""
        if mask is None or self._state is None:
            self._state = None
        else:
            for values in self._state.values():
                values[np.asarray(mask, dtype=bool)] = 0.0

    def describe(self) -> dict:
        out = {"name": self.name, "format": FORMAT_NAME,
               "hidden": [int(w.shape[0]) for w, _, _ in self.layers[:-1]]}
        if self.schedule:
            out["schedule"] = self.schedule.to_json()
        return out

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        """Write ``PATH.json`` and ``PATH.npz`` (PATH without suffix), each atomically; returns
        the JSON path."""
        path = Path(path)
        if path.suffix in (".json", ".npz"):
            path = path.with_suffix("")
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {}
        layers = []
        for k, (w, b, act) in enumerate(self.layers):
            arrays[f"w{k}"], arrays[f"b{k}"] = w, b
            layers.append({"weight": f"w{k}", "bias": f"b{k}", "activation": act})
        weights = path.with_suffix(".npz")
        with open_atomic(weights, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        description = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "weights": weights.name,
            "observation_layout": layout_description(),
            "normalisation": {"mean": self.obs_mean.tolist(), "var": self.obs_var.tolist(),
                              "epsilon": self.obs_epsilon, "clip": self.obs_clip},
            "layers": layers,
            "action": SCHEDULED_ACTION_RULE if self.schedule else ACTION_RULE,
            "training": self.training,
        }
        if self.schedule:
            description["schedule"] = self.schedule.to_json()
        json_path = path.with_suffix(".json")
        return write_json_atomic(json_path, description)


def _description_path(path: Path) -> Path:
    if path.is_dir():
        return path / "policy.json"
    if path.suffix == ".npz":
        return path.with_suffix(".json")
    return path


def _weights_path(json_path: Path, description: dict) -> Path:
    """The weights file a description names (default: beside it, same stem, ``.npz``)."""
    return json_path.parent / str(description.get("weights", json_path.with_suffix(".npz").name))


def policy_files(path: str | Path) -> tuple[Path, Path]:
    """The description and weights files that loading the policy at ``path`` reads
    (``path`` must hold a loadable policy: see :func:`load_policy`)."""
    json_path = _description_path(Path(path))
    return json_path, _weights_path(json_path, json.loads(json_path.read_text()))


def _layout_difference(saved: Any) -> str | None:
    """What differs between a saved layout description and this build's, or None."""
    current = layout_description()
    if not isinstance(saved, dict):
        return "observation_layout: missing or not an object"
    for key, value in current.items():
        if key not in saved:
            return f"observation_layout.{key}: missing"
        if key == "fields" and saved[key] != value:
            saved_fields = list(saved[key]) if isinstance(saved[key], list) else []
            missing = [f for f in value if f not in saved_fields]
            extra = [f for f in saved_fields if f not in value]
            if missing or extra:
                return (f"observation_layout.fields: the file lacks {missing or 'nothing'} "
                        f"and has {extra or 'nothing'} beyond this build's")
            return "observation_layout.fields: same fields in a different order"
        if saved[key] != value:
            return f"observation_layout.{key}: the file has {saved[key]!r}, this build {value!r}"
    return None


def _appended_since(saved: Any) -> int:
    """How many fields this build's layout appended to a saved older one (0: not such a layout).

    Layouts only ever grew at the end, keeping every scale: a network saved under an older
    layout reads the same fields in the same places, and ignores the new ones."""
    current = layout_description()
    if not isinstance(saved, dict) or not isinstance(saved.get("fields"), list):
        return 0
    fields = saved["fields"]
    if not (0 < len(fields) < len(current["fields"]) and fields == current["fields"][:len(fields)]):
        return 0
    if saved.get("size") != len(fields) or not isinstance(saved.get("version"), int) \
            or saved["version"] >= current["version"]:
        return 0
    same = all(saved.get(key) == value for key, value in current.items()
               if key not in ("version", "size", "fields"))
    return len(current["fields"]) - len(fields) if same else 0


def ignoring_inputs(layers: list, var: np.ndarray, ignored: np.ndarray) -> tuple[list, np.ndarray]:
    """(layers, var) of the network cut off from the inputs where ``ignored`` is true: zero
    first-layer weights, and variance 1 so that the normalisation stays finite; it then acts
    the same whatever those inputs read."""
    w0 = np.array(layers[0][0], np.float32)
    w0[:, ignored] = 0.0
    return [(w0, *layers[0][1:]), *layers[1:]], np.where(ignored, np.float32(1.0), var).astype(np.float32)


def _with_inputs_appended(layers: list, mean: np.ndarray, var: np.ndarray, count: int) -> tuple:
    """The network with ``count`` more inputs that it ignores (mean 0)."""
    if not layers or np.ndim(layers[0][0]) != 2 or np.shape(layers[0][0])[1] != len(mean):
        return layers, mean, var  # MLPPolicy's checks name the mismatch
    w0 = np.concatenate([np.asarray(layers[0][0], np.float32),
                         np.zeros((np.shape(layers[0][0])[0], count), np.float32)], axis=1)
    mean = np.concatenate([mean, np.zeros(count, np.float32)])
    ignored = np.arange(len(mean)) >= len(mean) - count
    layers, var = ignoring_inputs([(w0, *layers[0][1:]), *layers[1:]], np.concatenate([var, np.ones(count)]),
                                  ignored)
    return layers, mean, var


def _member_header(zf: zipfile.ZipFile, member: str, where: str) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of the .npy array ``member`` of an open npz, from its header alone."""
    try:
        with zf.open(member) as fh:
            version = np.lib.format.read_magic(fh)
            read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                           (2, 0): np.lib.format.read_array_header_2_0}.get(version)
            if read_header is None:
                raise ValueError(f"npy format version {version}")
            shape, fortran_order, dtype = read_header(fh)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise PolicyError(f"{where}: not a readable array ({limits.shown(str(exc))})") from None
    if dtype.kind != "f" or dtype.itemsize not in WEIGHT_ITEMSIZES or dtype.hasobject:
        raise PolicyError(f"{where}: expected float32 or float64 values, the file has {dtype}")
    return shape, dtype


def _read_member(zf: zipfile.ZipFile, member: str, where: str) -> np.ndarray:
    """The array ``member`` (its header already checked), read without unpickling."""
    try:
        with zf.open(member) as fh:
            return np.lib.format.read_array(fh, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise PolicyError(f"{where}: corrupt array ({limits.shown(str(exc))})") from None


def _read_weights(weights_path: Path, layer_specs: list[dict], input_width: int) -> list[tuple]:
    """(weight, bias, activation) of every layer, each array's shape and dtype checked against
    the layer chain from its npy header before it is read; members the layers do not name
    are never read, and a weights file whose directory announces a member larger than the
    widest layer allows is refused unread."""
    member_bytes = MAX_MEMBER_HEADER_BYTES + limits.MAX_POLICY_WIDTH ** 2 * max(WEIGHT_ITEMSIZES)
    try:
        with zipfile.ZipFile(weights_path) as zf:
            infos = zf.infolist()
            if len(infos) > limits.MAX_POLICY_MEMBERS:
                raise PolicyError(f"{weights_path}: {len(infos)} arrays, more than "
                                  f"{limits.MAX_POLICY_MEMBERS}")
            for info in infos:
                if info.file_size > member_bytes:
                    raise PolicyError(f"{weights_path}: {limits.shown(info.filename)}: "
                                      f"{info.file_size} bytes, larger than any layer may be "
                                      f"({member_bytes} bytes)")
            members = {info.filename for info in infos}
            layers = []
            width = input_width
            for k, spec in enumerate(layer_specs):
                arrays = []
                for key in ("weight", "bias"):
                    member = f"{spec[key]}.npy"
                    where = f"{weights_path}: layers[{k}].{key} {spec[key]!r}"
                    if member not in members:
                        raise PolicyError(f"{weights_path}: layers[{k}].{key}: array {spec[key]!r} "
                                          f"is not in the weights file")
                    shape, _ = _member_header(zf, member, where)
                    out = shape[0] if key == "weight" and len(shape) == 2 else None
                    expected = (out, width) if key == "weight" else (arrays[0].shape[0],)
                    if shape != expected or not 1 <= shape[0] <= limits.MAX_POLICY_WIDTH:
                        wanted = f"(out, {width})" if key == "weight" else str(expected)
                        raise PolicyError(f"{where}: expected a {key} of shape {wanted} with out in "
                                          f"[1, {limits.MAX_POLICY_WIDTH}], the file has {shape}")
                    arrays.append(_read_member(zf, member, where))
                layers.append((*arrays, spec["activation"]))
                width = arrays[0].shape[0]
            return layers
    except PolicyError:
        raise
    except FileNotFoundError:
        raise PolicyError(f"{weights_path}: no such weights file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise PolicyError(f"{weights_path}: corrupt weights file ({limits.shown(str(exc))})") from None


def _layer_specs(specs: Any, where: str) -> list[dict]:
    """The description's ``layers``: 1 to MAX_POLICY_LAYERS objects naming a weight and a bias
    array and an activation."""
    if not isinstance(specs, list) or not 1 <= len(specs) <= limits.MAX_POLICY_LAYERS:
        raise PolicyError(f"{where}: layers: must be a list of 1 to {limits.MAX_POLICY_LAYERS} layers, "
                          f"got {limits.shown(specs)}")
    for k, spec in enumerate(specs):
        if not isinstance(spec, dict) or set(spec) != LAYER_KEYS:
            raise PolicyError(f"{where}: layers[{k}]: must be an object with exactly "
                              f"{', '.join(sorted(LAYER_KEYS))}, got {limits.shown(spec)}")
        for key in ("weight", "bias"):
            limits.check_name(spec[key], f"{where}: layers[{k}].{key}", PolicyError)
        if spec["activation"] not in ACTIVATIONS:
            raise PolicyError(f"{where}: layers[{k}].activation: must be one of {ACTIVATIONS}, "
                              f"got {limits.shown(spec['activation'])}")
    return specs


def _normalisation(norm: Any, size: int, where: str) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(mean, var, epsilon, clip) of the description's ``normalisation``: ``size`` finite numbers
    each, var >= 0, epsilon in [0, MAX_NORMALISATION_EPSILON] with var + epsilon > 0, and clip
    in (0, MAX_NORMALISATION_CLIP]."""
    where = f"{where}: normalisation"
    if not isinstance(norm, dict) or not {"mean", "var"} <= set(norm) <= NORMALISATION_KEYS:
        raise PolicyError(f"{where}: must be an object with mean and var (and optionally epsilon "
                          f"and clip), got {limits.shown(norm)}")
    columns = {}
    for key in ("mean", "var"):
        values = norm[key]
        if not isinstance(values, list) or len(values) != size:
            raise PolicyError(f"{where}.{key}: must be a list of {size} numbers, got {limits.shown(values)}")
        minimum = 0.0 if key == "var" else None
        columns[key] = np.array([limits.number(v, f"{where}.{key}[{i}]", PolicyError, minimum)
                                 for i, v in enumerate(values)], dtype=np.float32)
    epsilon = limits.number(norm.get("epsilon", DEFAULT_EPSILON), f"{where}.epsilon", PolicyError, 0.0,
                            limits.MAX_NORMALISATION_EPSILON)
    clip = limits.number(norm.get("clip", DEFAULT_CLIP), f"{where}.clip", PolicyError, 0.0,
                         limits.MAX_NORMALISATION_CLIP, above=True)
    if np.any(columns["var"] + np.float32(epsilon) <= 0):
        raise PolicyError(f"{where}.epsilon: var + epsilon must be > 0 everywhere (epsilon {epsilon:g})")
    return columns["mean"], columns["var"], epsilon, clip


def load_policy(path: str | Path, name: str | None = None) -> MLPPolicy:
    """Load a learned policy (``.json``, ``.npz`` or a folder); never unpickles.

    Every field of the description is checked (types, ranges, the name's characters) and
    every array's shape and dtype against the layer chain before it is read."""
    json_path = _description_path(Path(path))
    description = limits.read_json(json_path, PolicyError, "corrupt policy description: ")
    where = str(json_path)
    if not isinstance(description, dict):
        raise PolicyError(f"{json_path}: corrupt policy description (not a JSON object)")
    if description.get("format") != FORMAT_NAME:
        raise PolicyError(f"{json_path}: format: expected {FORMAT_NAME!r}, "
                          f"got {limits.shown(description.get('format'))}")
    if description.get("format_version") != FORMAT_VERSION:
        raise PolicyError(f"{json_path}: format_version: this build reads {FORMAT_VERSION}, "
                          f"the file is {limits.shown(description.get('format_version'))}")
    policy_name = limits.check_name(
        name if name is not None else description.get("name", _default_name(json_path)),
        f"{json_path}: name", PolicyError)
    diff = _layout_difference(description.get("observation_layout"))
    appended = 0 if diff is None else _appended_since(description.get("observation_layout"))
    if diff is not None and not appended:
        raise PolicyError(f"{json_path}: observation layout does not match: {diff}")
    try:
        schedule = ActionSchedule.from_json(description.get("schedule"), f"{json_path}: schedule")
    except ScheduleError as exc:
        raise PolicyError(str(exc)) from None
    rule = SCHEDULED_ACTION_RULE if schedule else ACTION_RULE
    if description.get("action", ACTION_RULE) != rule:
        raise PolicyError(f"{json_path}: action: this build applies {rule!r}, "
                          f"the file says {limits.shown(description.get('action'))}")
    for key in ("normalisation", "layers"):
        if key not in description:
            raise PolicyError(f"{json_path}: {key}: missing required key")
    weights = description.get("weights", json_path.with_suffix(".npz").name)
    if not isinstance(weights, str) or not weights or "\0" in weights:
        raise PolicyError(f"{json_path}: weights: must be a file name, got {limits.shown(weights)}")
    training = description.get("training", {})
    if not isinstance(training, dict):
        raise PolicyError(f"{json_path}: training: must be an object, got {limits.shown(training)}")
    input_width = OBS_SIZE - appended
    mean, var, epsilon, clip = _normalisation(description["normalisation"], input_width, where)
    layers = _read_weights(_weights_path(json_path, description), _layer_specs(description["layers"], where),
                           input_width)
    if appended:
        layers, mean, var = _with_inputs_appended(layers, mean, var, appended)
    try:
        return MLPPolicy(layers, mean, var, epsilon, clip, name=policy_name, training=training,
                         schedule=schedule)
    except PolicyError as exc:
        raise PolicyError(f"{json_path}: {exc}") from None


def _default_name(json_path: Path) -> str:
    """The name of a description that gives none: its file's (or folder's) stem, made safe."""
    stem = json_path.parent.name if json_path.name == "policy.json" else json_path.stem
    return limits.safe_name(stem, "policy")


def shipped_policy_path() -> Path:
    """The JSON description of the shipped ``ppo`` policy."""
    return Path(str(resources.files("uchain_marl") / "policies" / "data" / f"{SHIPPED_NAME}.json"))


def shipped_policy() -> MLPPolicy:
    """The shipped ``ppo`` policy (the registry's entry for that name)."""
    return load_policy(shipped_policy_path(), name=SHIPPED_NAME)
