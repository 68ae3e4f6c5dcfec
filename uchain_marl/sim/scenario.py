"""Scenario files: the one format for presets and users' maps (docs/scenarios.md).

A scenario names a tunnel (a centerline and width, or a procedural recipe), a
head script, a relay pool, a start mode, a duration, a radio preset (or
overrides) and a seed. Presets are JSON files in ``uchain_marl/scenarios``.

Every problem raises :class:`ScenarioError` naming the file and the field, with
the closest valid key suggested for unknown keys.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from .common import END_CLEARANCE_M
from .faults import parse_faults
from .radio import RadioParams, radio_preset
from .tunnel import Tunnel, TunnelError, random_tunnel, serpentine_tunnel

SCENARIO_KEYS = {
    "name", "description", "tunnel", "head", "relays", "start", "duration_s", "radio",
    "seed", "dynamics", "faults",
}
TUNNEL_KEYS = {"centerline", "width_m", "procedural"}
#: procedural layouts: the generator of each, and the recipe keys it takes (besides
#: ``layout`` and ``min_length_m``)
PROCEDURAL_LAYOUTS = {
    "corridor": (random_tunnel, {"n_segments", "segment_m", "width_m", "max_turn_deg", "room_probability",
                                 "room_width_m"}),
    "serpentine": (serpentine_tunnel, {"legs", "leg_m", "width_m", "rock_m", "room_probability",
                                       "room_width_m", "room_m"}),
}
PROCEDURAL_KEYS = {"layout", "min_length_m"}.union(*(keys for _, keys in PROCEDURAL_LAYOUTS.values()))
HEAD_KEYS = {"mode", "position_m", "speed_mps", "travel_s", "start_m", "period_s"}
HEAD_MODES = ("static", "explore", "back_and_forth")
START_MODES = ("random", "base")
DYNAMICS_MODES = ("2d", "centerline")
#: maximum relay pool size a scenario may ask for
MAX_RELAYS = 32
#: procedural recipes: [low, high] ranges, and the most segments a recipe may ask for
PROCEDURAL_RANGES = ("segment_m", "width_m", "room_width_m", "leg_m", "rock_m", "room_m")
MAX_PROCEDURAL_SEGMENTS = 64
#: second word of a procedural tunnel's random seed, ``[episode seed, TUNNEL_STREAM]``: the
#: tunnel's draws stay apart from every other use of the episode seed
TUNNEL_STREAM = 7


@dataclass(frozen=True)
class HeadScript:
    """How the head moves. ``explore``: forward from ``start_m`` at ``speed_mps``
    for ``travel_s`` then still; ``back_and_forth``: forward and back between
    ``start_m`` and ``start_m + speed * travel_s`` forever; ``static``: at
    ``position_m``."""

    mode: str = "static"
    position_m: float = 0.0
    speed_mps: float = 0.2
    travel_s: float = 50.0
    start_m: float = 0.5

    @property
    def reach_m(self) -> float:
        """Farthest abscissa the script asks for."""
        if self.mode == "static":
            return self.position_m
        return self.start_m + self.speed_mps * self.travel_s

    def initial_position_m(self) -> float:
        return self.position_m if self.mode == "static" else self.start_m

    def commanded_speed_mps(self, t_s: np.ndarray | float) -> np.ndarray:
        """Forward speed the script asks for at time t (the head override may cut it)."""
        t = np.asarray(t_s, dtype=float)
        if self.mode == "static":
            return np.zeros_like(t)
        if self.mode == "explore":
            return np.where(t < self.travel_s, self.speed_mps, 0.0)
        leg = np.floor(t / self.travel_s).astype(int)
        return np.where(leg % 2 == 0, self.speed_mps, -self.speed_mps)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``tunnel`` is None for procedural maps (see ``tunnel_for_seed``)."""

    name: str
    tunnel: Tunnel | None
    head: HeadScript
    relays: int
    start: str
    duration_s: float
    radio: RadioParams
    seed: int = 0
    dynamics: str = "2d"
    procedural: dict | None = None
    faults: tuple = ()
    description: str = ""
    source: str = "<dict>"
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    def tunnel_for_seed(self, seed: int) -> Tunnel:
        """The tunnel an episode with this seed flies: the fixed one, or the procedural
        one drawn for the seed (the same map every time, whatever else the seed drives)."""
        if self.tunnel is not None:
            return self.tunnel
        rng = np.random.default_rng([seed, TUNNEL_STREAM])
        recipe = dict(self.procedural or {})
        min_length = float(recipe.pop("min_length_m", self.head.reach_m + 2 * END_CLEARANCE_M))
        generator, _ = PROCEDURAL_LAYOUTS[recipe.pop("layout", "corridor")]
        for _ in range(200):
            try:
                tunnel = generator(rng, **{k: _tuple(v) for k, v in recipe.items()})
            except TunnelError as exc:
                raise ScenarioError(f"{self.source}: tunnel.procedural: {exc}") from None
            if tunnel.length_m >= max(min_length, self.head.reach_m + END_CLEARANCE_M):
                return tunnel
        raise ScenarioError(
            f"{self.source}: tunnel.procedural: cannot draw a tunnel longer than {min_length} m"
        )

    def with_overrides(self, **overrides: Any) -> Scenario:
        """Re-validate the scenario with top-level keys replaced."""
        raw = copy.deepcopy(self.raw)
        for key, value in overrides.items():
            if key == "radio" and isinstance(value, dict) and isinstance(raw.get("radio"), dict):
                raw["radio"] = {**raw["radio"], **value}
            elif key == "radio" and isinstance(value, dict):
                raw["radio"] = {"preset": raw.get("radio", "paper"), **value}
            else:
                raw[key] = value
        return parse_scenario(raw, self.source)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.radio.control_dt_s))


def _tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def _unknown(keys: set, valid: set, where: str, source: str) -> None:
    for key in sorted(keys - valid):
        close = difflib.get_close_matches(key, sorted(valid), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ScenarioError(f"{source}: {where}{key}: unknown key{hint}")


def _number(value: Any, field_name: str, source: str, minimum: float | None = None,
            strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{source}: {field_name}: must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{source}: {field_name}: must be finite, got {value!r}")
    if minimum is not None and (value <= minimum if strict else value < minimum):
        op = ">" if strict else ">="
        raise ScenarioError(f"{source}: {field_name}: must be {op} {minimum}, got {value!r}")
    return float(value)


def _range(value: Any, field_name: str, source: str, integer: bool = False) -> tuple[float, float]:
    """A [low, high] pair with 0 < low <= high (integers >= 1 when ``integer``)."""
    if not isinstance(value, list) or len(value) != 2:
        raise ScenarioError(f"{source}: {field_name}: must be a [low, high] pair, got {value!r}")
    if integer and not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        raise ScenarioError(f"{source}: {field_name}: must be two integers, got {value!r}")
    low, high = (_number(v, field_name, source, 0.0, strict=True) for v in value)
    if low > high:
        raise ScenarioError(f"{source}: {field_name}: low {low:g} is above high {high:g}")
    return low, high


def _check_procedural(recipe: dict, source: str) -> None:
    """Validate a procedural recipe's values (they are only drawn when a tunnel is built)."""
    where = "tunnel.procedural."
    layout = recipe.get("layout", "corridor")
    if not isinstance(layout, str) or layout not in PROCEDURAL_LAYOUTS:
        raise ScenarioError(f"{source}: {where}layout: must be one of {tuple(PROCEDURAL_LAYOUTS)}, "
                            f"got {layout!r}")
    _, layout_keys = PROCEDURAL_LAYOUTS[layout]
    for key in sorted(set(recipe) - layout_keys - {"layout", "min_length_m"}):
        raise ScenarioError(f"{source}: {where}{key}: not a key of the {layout!r} layout "
                            f"(its keys: {', '.join(sorted(layout_keys))})")
    for key in ("n_segments", "legs"):
        if key in recipe:
            _, most = _range(recipe[key], where + key, source, integer=True)
            if most > MAX_PROCEDURAL_SEGMENTS:
                raise ScenarioError(f"{source}: {where}{key}: at most {MAX_PROCEDURAL_SEGMENTS}, "
                                    f"got {most:g}")
    for key in PROCEDURAL_RANGES:
        if key in recipe:
            _range(recipe[key], where + key, source)
    if "max_turn_deg" in recipe:
        turn = _number(recipe["max_turn_deg"], where + "max_turn_deg", source, 0.0)
        if turn > 180.0:
            raise ScenarioError(f"{source}: {where}max_turn_deg: must be <= 180, got {turn:g}")
    if "room_probability" in recipe:
        chance = _number(recipe["room_probability"], where + "room_probability", source, 0.0)
        if chance > 1.0:
            raise ScenarioError(f"{source}: {where}room_probability: must be <= 1, got {chance:g}")
    if "min_length_m" in recipe:
        _number(recipe["min_length_m"], where + "min_length_m", source, 0.0, strict=True)


def parse_scenario(data: Any, source: str = "<dict>") -> Scenario:
    """Validate a scenario dict (see module docstring)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a JSON object")
    _unknown(set(data), SCENARIO_KEYS, "", source)
    for key in ("tunnel", "head", "relays"):
        if key not in data:
            raise ScenarioError(f"{source}: {key}: missing required key")
    name = data.get("name", Path(source).stem if source != "<dict>" else "scenario")
    if not isinstance(name, str):
        raise ScenarioError(f"{source}: name: must be a string")

    tunnel_spec = data["tunnel"]
    if not isinstance(tunnel_spec, dict):
        raise ScenarioError(f"{source}: tunnel: must be an object")
    _unknown(set(tunnel_spec), TUNNEL_KEYS, "tunnel.", source)
    tunnel = None
    procedural = None
    if "procedural" in tunnel_spec:
        procedural = tunnel_spec["procedural"]
        if not isinstance(procedural, dict):
            raise ScenarioError(f"{source}: tunnel.procedural: must be an object")
        _unknown(set(procedural), PROCEDURAL_KEYS, "tunnel.procedural.", source)
        _check_procedural(procedural, source)
    else:
        for key in ("centerline", "width_m"):
            if key not in tunnel_spec:
                raise ScenarioError(f"{source}: tunnel.{key}: missing required key")
        try:
            tunnel = Tunnel.from_centerline(tunnel_spec["centerline"], tunnel_spec["width_m"], name)
        except TunnelError as exc:
            raise ScenarioError(f"{source}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"{source}: tunnel: {exc}") from None

    head_spec = data["head"]
    if not isinstance(head_spec, dict):
        raise ScenarioError(f"{source}: head: must be an object")
    _unknown(set(head_spec), HEAD_KEYS, "head.", source)
    mode = head_spec.get("mode", "static")
    if mode not in HEAD_MODES:
        raise ScenarioError(f"{source}: head.mode: must be one of {HEAD_MODES}, got {mode!r}")
    head_kwargs: dict[str, Any] = {"mode": mode}
    if mode == "static":
        if "position_m" not in head_spec:
            raise ScenarioError(f"{source}: head.position_m: missing (required for static)")
        head_kwargs["position_m"] = _number(head_spec["position_m"], "head.position_m", source,
                                            0.0, strict=True)
    else:
        for key in ("speed_mps", "travel_s"):
            if key not in head_spec:
                raise ScenarioError(f"{source}: head.{key}: missing (required for {mode})")
            head_kwargs[key] = _number(head_spec[key], f"head.{key}", source, 0.0, strict=True)
        if "start_m" in head_spec:
            head_kwargs["start_m"] = _number(head_spec["start_m"], "head.start_m", source, 0.0,
                                             strict=True)
    head = HeadScript(**head_kwargs)
    if tunnel is not None and head.reach_m > tunnel.length_m:
        raise ScenarioError(
            f"{source}: head: the head would reach {head.reach_m:.2f} m, past the tunnel's end "
            f"at {tunnel.length_m:.2f} m"
        )

    relays = data["relays"]
    if isinstance(relays, bool) or not isinstance(relays, int) or not 0 <= relays <= MAX_RELAYS:
        raise ScenarioError(f"{source}: relays: must be an integer in [0, {MAX_RELAYS}], "
                            f"got {relays!r}")
    start = data.get("start", "base")
    if start not in START_MODES:
        raise ScenarioError(f"{source}: start: must be one of {START_MODES}, got {start!r}")
    if start == "random" and head.initial_position_m() < 2 * END_CLEARANCE_M:
        raise ScenarioError(f"{source}: start: random starts need the head beyond "
                            f"{2 * END_CLEARANCE_M} m")
    duration = _number(data.get("duration_s", 120.0), "duration_s", source, 0.0, strict=True)
    try:
        radio = radio_preset(data.get("radio", "paper"))
    except ValueError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{source}: seed: must be a non-negative integer, got {seed!r}")
    dynamics = data.get("dynamics", "2d")
    if dynamics not in DYNAMICS_MODES:
        raise ScenarioError(f"{source}: dynamics: must be one of {DYNAMICS_MODES}, "
                            f"got {dynamics!r}")
    faults = parse_faults(data.get("faults", []), relays, duration, source)
    return Scenario(
        name=name, tunnel=tunnel, head=head, relays=relays, start=start, duration_s=duration,
        radio=radio, seed=seed, dynamics=dynamics, procedural=procedural, faults=faults,
        description=str(data.get("description", "")), source=source, raw=copy.deepcopy(data),
    )


def preset_names() -> list[str]:
    """Names of the scenario presets shipped in the package."""
    folder = resources.files("uchain_marl") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".json"))


def load_scenario(spec: str | Path | dict | Scenario) -> Scenario:
    """A preset name, a path to a scenario JSON file, a dict, or a Scenario."""
    if isinstance(spec, Scenario):
        return spec
    if isinstance(spec, dict):
        return parse_scenario(spec)
    text_spec = str(spec)
    if text_spec in preset_names():
        path = resources.files("uchain_marl") / "scenarios" / f"{text_spec}.json"
        return parse_scenario(json.loads(path.read_text()), f"{text_spec}")
    path = Path(text_spec)
    if not path.exists():
        names = preset_names()
        close = difflib.get_close_matches(text_spec, names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ScenarioError(f"{text_spec}: no such scenario preset or file{hint}; "
                            f"presets: {', '.join(names)}")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} "
                            f"column {exc.colno}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    return parse_scenario(data, str(path))
