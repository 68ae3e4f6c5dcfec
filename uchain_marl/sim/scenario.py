"""Scenario files: the one format for presets and users' maps (docs/scenarios.md).

A scenario names a tunnel (a centerline and width, or a procedural recipe), a
head script, a relay pool, a start mode, a duration, a radio preset (or
overrides) and a seed. Presets are JSON files in ``uchain_marl/scenarios``.

Every problem raises :class:`ScenarioError` naming the file and the field, with
the closest valid key suggested for unknown keys. Values are held to the
documented limits of :mod:`uchain_marl.limits` (docs/limits.md): numbers are JSON
numbers (not bools or strings), finite and in range; names match
``limits.NAME_PATTERN``; a file is read by :func:`uchain_marl.limits.read_json`.
"""

from __future__ import annotations

import copy
import difflib
import inspect
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import limits
from ..errors import ScenarioError
from ..limits import MAX_RELAYS
from .common import END_CLEARANCE_M
from .faults import parse_faults
from .radio import RadioParams, radio_preset
from .suite import is_family_reference, parse_reference
from .tunnel import TURN_SIGNS, Tunnel, TunnelError, random_tunnel, serpentine_tunnel

SCENARIO_KEYS = {
    "name", "description", "tunnel", "head", "relays", "start", "duration_s", "radio",
    "seed", "dynamics", "faults",
}
TUNNEL_KEYS = {"centerline", "width_m", "procedural"}
#: procedural layouts: the generator of each, and the recipe keys it takes (besides
#: ``layout`` and ``min_length_m``)
PROCEDURAL_LAYOUTS = {
    "corridor": (random_tunnel, {"n_segments", "segment_m", "width_m", "max_turn_deg", "room_probability",
                                 "room_width_m", "turns", "n_turns", "turn_deg", "width_sd_m"}),
    "serpentine": (serpentine_tunnel, {"legs", "leg_m", "width_m", "rock_m", "room_probability",
                                       "room_width_m", "room_m"}),
}
PROCEDURAL_KEYS = {"layout", "min_length_m"}.union(*(keys for _, keys in PROCEDURAL_LAYOUTS.values()))
HEAD_KEYS = {"mode", "position_m", "speed_mps", "travel_s", "start_m", "period_s"}
HEAD_MODES = ("static", "explore", "back_and_forth")
START_MODES = ("random", "base")
DYNAMICS_MODES = ("2d", "centerline")
#: procedural recipes: [low, high] ranges, and the most segments a recipe may ask for
PROCEDURAL_RANGES = ("segment_m", "width_m", "room_width_m", "leg_m", "rock_m", "room_m")
MAX_PROCEDURAL_SEGMENTS = 64
#: a corridor's turn pattern (``turns``): letters of tunnel.TURN_SIGNS; the largest turn of
#: one, degrees (a turn of 180 degrees doubles back)
TURN_PATTERN = re.compile(f"[{''.join(TURN_SIGNS)}]{{1,{MAX_PROCEDURAL_SEGMENTS - 1}}}")
MAX_TURN_DEG = 179.0
#: the corridor keys a turn pattern replaces, and those that only apply with one
PATTERN_REPLACES = ("n_segments", "max_turn_deg")
PATTERN_ONLY = ("n_turns", "turn_deg")
#: second word of a procedural tunnel's random seed, ``[episode seed, TUNNEL_STREAM]``: the
#: tunnel's draws stay apart from every other use of the episode seed
TUNNEL_STREAM = 7
#: the folder of the presets, inside the package
PRESETS_FOLDER = "scenarios"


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
        raise ScenarioError(f"{source}: {where}{limits.key_text(key)}: unknown key{hint}")


def _number(value: Any, field_name: str, source: str, minimum: float | None = None,
            strict: bool = False, maximum: float | None = None) -> float:
    return limits.number(value, f"{source}: {field_name}", ScenarioError, minimum, maximum, strict)


def _range(value: Any, field_name: str, source: str, maximum: float,
           integer: bool = False) -> tuple[float, float]:
    """A [low, high] pair with 0 < low <= high <= maximum (integers >= 1 when ``integer``)."""
    if not isinstance(value, list) or len(value) != 2:
        raise ScenarioError(f"{source}: {field_name}: must be a [low, high] pair, "
                            f"got {limits.shown(value)}")
    if integer:
        low, high = (limits.integer(v, f"{source}: {field_name}", ScenarioError, 1, int(maximum))
                     for v in value)
    else:
        low, high = (_number(v, field_name, source, 0.0, strict=True, maximum=maximum) for v in value)
    if low > high:
        raise ScenarioError(f"{source}: {field_name}: low {low:g} is above high {high:g}")
    return low, high


def _layout_default(layout: str, key: str) -> list:
    """A procedural generator's default [low, high] range for ``key``."""
    generator, _ = PROCEDURAL_LAYOUTS[layout]
    return list(inspect.signature(generator).parameters[key].default)


def _check_procedural(recipe: dict, source: str) -> float:
    """Validate a procedural recipe's values (they are only drawn when a tunnel is built);
    returns a bound on the longest tunnel it can draw, metres."""
    where = "tunnel.procedural."
    layout = recipe.get("layout", "corridor")
    if not isinstance(layout, str) or layout not in PROCEDURAL_LAYOUTS:
        raise ScenarioError(f"{source}: {where}layout: must be one of {tuple(PROCEDURAL_LAYOUTS)}, "
                            f"got {limits.shown(layout)}")
    _, layout_keys = PROCEDURAL_LAYOUTS[layout]
    for key in sorted(set(recipe) - layout_keys - {"layout", "min_length_m"}):
        raise ScenarioError(f"{source}: {where}{limits.key_text(key)}: not a key of the {layout!r} layout "
                            f"(its keys: {', '.join(sorted(layout_keys))})")
    # the segments (legs) and their lengths bound the tunnel's length
    count_key, length_key = ("n_segments", "segment_m") if layout == "corridor" else ("legs", "leg_m")
    if "turns" in recipe:
        most = _check_turn_pattern(recipe, source) + 1
    else:
        for key in PATTERN_ONLY:
            if key in recipe:
                raise ScenarioError(f"{source}: {where}{key}: only used with a turn pattern (turns)")
        _, most = _range(recipe.get(count_key, _layout_default(layout, count_key)), where + count_key,
                         source, MAX_PROCEDURAL_SEGMENTS, integer=True)
    _, longest_m = _range(recipe.get(length_key, _layout_default(layout, length_key)), where + length_key,
                          source, limits.MAX_COORDINATE_M / MAX_PROCEDURAL_SEGMENTS)
    reach_m = most * longest_m
    for key in ("width_m", "room_width_m", "rock_m", "room_m"):
        if key in recipe:
            _range(recipe[key], where + key, source, limits.MAX_WIDTH_M)
    if layout == "serpentine":
        # each U-turn adds at most a corridor width and a slab of rock to the path
        _, widest_m = _range(recipe.get("width_m", _layout_default(layout, "width_m")), where + "width_m",
                             source, limits.MAX_WIDTH_M)
        _, thickest_m = _range(recipe.get("rock_m", _layout_default(layout, "rock_m")), where + "rock_m",
                               source, limits.MAX_WIDTH_M)
        reach_m += most * 2.0 * (widest_m + thickest_m)
    if "width_sd_m" in recipe:
        _number(recipe["width_sd_m"], where + "width_sd_m", source, 0.0, maximum=limits.MAX_WIDTH_M)
    if "max_turn_deg" in recipe:
        _number(recipe["max_turn_deg"], where + "max_turn_deg", source, 0.0, maximum=180.0)
    if "room_probability" in recipe:
        _number(recipe["room_probability"], where + "room_probability", source, 0.0, maximum=1.0)
    if "min_length_m" in recipe:
        _number(recipe["min_length_m"], where + "min_length_m", source, 0.0, strict=True,
                maximum=reach_m)
    return reach_m


def _check_turn_pattern(recipe: dict, source: str) -> int:
    """Validate a corridor's turn pattern (``turns``, ``n_turns``, ``turn_deg``); returns the
    most turns it draws."""
    where = "tunnel.procedural."
    pattern = recipe["turns"]
    if not isinstance(pattern, str) or not TURN_PATTERN.fullmatch(pattern):
        raise ScenarioError(f"{source}: {where}turns: must be 1 to {MAX_PROCEDURAL_SEGMENTS - 1} letters "
                            f"{' or '.join(TURN_SIGNS)} (left, right), got {limits.shown(pattern)}")
    for key in PATTERN_REPLACES:
        if key in recipe:
            raise ScenarioError(f"{source}: {where}{key}: not used with a turn pattern (turns sets the "
                                f"turns; use n_turns and turn_deg)")
    _, most = _range(recipe.get("n_turns", [len(pattern)] * 2), where + "n_turns", source,
                     MAX_PROCEDURAL_SEGMENTS - 1, integer=True)
    if "turn_deg" in recipe:
        _range(recipe["turn_deg"], where + "turn_deg", source, MAX_TURN_DEG)
    return int(most)


def _centerline(spec: Any, source: str) -> list:
    """The centerline as a list of [x, y] pairs of JSON numbers within MAX_COORDINATE_M."""
    where = "tunnel.centerline"
    if not isinstance(spec, list) or not 2 <= len(spec) <= limits.MAX_CENTERLINE_POINTS:
        raise ScenarioError(f"{source}: {where}: must be a list of 2 to {limits.MAX_CENTERLINE_POINTS} "
                            f"[x, y] pairs, got {limits.shown(spec)}")
    for k, point in enumerate(spec):
        if not isinstance(point, list) or len(point) != 2:
            raise ScenarioError(f"{source}: {where}[{k}]: must be an [x, y] pair, "
                                f"got {limits.shown(point)}")
        for axis, value in zip("xy", point, strict=True):
            _number(value, f"{where}[{k}].{axis}", source, -limits.MAX_COORDINATE_M,
                    maximum=limits.MAX_COORDINATE_M)
    return spec


def _widths(spec: Any, source: str) -> float | list:
    """One width or a list of widths, each in (0, MAX_WIDTH_M]."""
    values = spec if isinstance(spec, list) else [spec]
    for k, value in enumerate(values):
        field_name = f"tunnel.width_m[{k}]" if isinstance(spec, list) else "tunnel.width_m"
        _number(value, field_name, source, 0.0, strict=True, maximum=limits.MAX_WIDTH_M)
    return spec


def _default_name(source: str) -> str:
    """The name of a scenario that gives none: its file's stem, made a safe name."""
    return "scenario" if source == "<dict>" else limits.safe_name(Path(source).stem, "scenario")


def parse_scenario(data: Any, source: str = "<dict>") -> Scenario:
    """Validate a scenario dict (see module docstring)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a JSON object")
    limits.check_depth(data, source, ScenarioError)
    _unknown(set(data), SCENARIO_KEYS, "", source)
    for key in ("tunnel", "head", "relays"):
        if key not in data:
            raise ScenarioError(f"{source}: {key}: missing required key")
    name = limits.check_name(data["name"], f"{source}: name", ScenarioError) if "name" in data \
        else _default_name(source)
    description = limits.text(data.get("description", ""), f"{source}: description", ScenarioError)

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
        longest_m = _check_procedural(procedural, source)
    else:
        for key in ("centerline", "width_m"):
            if key not in tunnel_spec:
                raise ScenarioError(f"{source}: tunnel.{key}: missing required key")
        try:
            tunnel = Tunnel.from_centerline(_centerline(tunnel_spec["centerline"], source),
                                            _widths(tunnel_spec["width_m"], source), name)
        except TunnelError as exc:
            raise ScenarioError(f"{source}: {exc}") from None
        longest_m = tunnel.length_m

    head_spec = data["head"]
    if not isinstance(head_spec, dict):
        raise ScenarioError(f"{source}: head: must be an object")
    _unknown(set(head_spec), HEAD_KEYS, "head.", source)
    mode = head_spec.get("mode", "static")
    if not isinstance(mode, str) or mode not in HEAD_MODES:
        raise ScenarioError(f"{source}: head.mode: must be one of {HEAD_MODES}, got {limits.shown(mode)}")
    head_kwargs: dict[str, Any] = {"mode": mode}
    if mode == "static":
        if "position_m" not in head_spec:
            raise ScenarioError(f"{source}: head.position_m: missing (required for static)")
        head_kwargs["position_m"] = _number(head_spec["position_m"], "head.position_m", source,
                                            0.0, strict=True, maximum=limits.MAX_COORDINATE_M)
    else:
        head_maxima = {"speed_mps": limits.MAX_SPEED_MPS, "travel_s": limits.MAX_DURATION_S}
        for key, maximum in head_maxima.items():
            if key not in head_spec:
                raise ScenarioError(f"{source}: head.{key}: missing (required for {mode})")
            head_kwargs[key] = _number(head_spec[key], f"head.{key}", source, 0.0, strict=True,
                                       maximum=maximum)
        if "start_m" in head_spec:
            head_kwargs["start_m"] = _number(head_spec["start_m"], "head.start_m", source, 0.0,
                                             strict=True, maximum=limits.MAX_COORDINATE_M)
    head = HeadScript(**head_kwargs)
    if head.reach_m > longest_m:
        end = "the tunnel's end" if tunnel is not None else "the longest tunnel the recipe draws"
        raise ScenarioError(
            f"{source}: head: the head would reach {head.reach_m:.2f} m, past {end} "
            f"at {longest_m:.2f} m"
        )

    relays = limits.integer(data["relays"], f"{source}: relays", ScenarioError, 0, MAX_RELAYS)
    start = data.get("start", "base")
    if not isinstance(start, str) or start not in START_MODES:
        raise ScenarioError(f"{source}: start: must be one of {START_MODES}, got {limits.shown(start)}")
    if start == "random" and head.initial_position_m() < 2 * END_CLEARANCE_M:
        raise ScenarioError(f"{source}: start: random starts need the head beyond "
                            f"{2 * END_CLEARANCE_M} m")
    duration = _number(data.get("duration_s", 120.0), "duration_s", source, 0.0, strict=True,
                       maximum=limits.MAX_DURATION_S)
    try:
        radio = radio_preset(data.get("radio", "paper"))
    except ValueError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    if duration / radio.control_dt_s > limits.MAX_EPISODE_STEPS:
        raise ScenarioError(f"{source}: duration_s: {duration:g} s at a control period of "
                            f"{radio.control_dt_s:g} s is more than {limits.MAX_EPISODE_STEPS} steps")
    seed = limits.seed(data.get("seed", 0), f"{source}: seed", ScenarioError)
    dynamics = data.get("dynamics", "2d")
    if not isinstance(dynamics, str) or dynamics not in DYNAMICS_MODES:
        raise ScenarioError(f"{source}: dynamics: must be one of {DYNAMICS_MODES}, "
                            f"got {limits.shown(dynamics)}")
    faults = parse_faults(data.get("faults", []), relays, duration, source)
    return Scenario(
        name=name, tunnel=tunnel, head=head, relays=relays, start=start, duration_s=duration,
        radio=radio, seed=seed, dynamics=dynamics, procedural=procedural, faults=faults,
        description=description, source=source, raw=copy.deepcopy(data),
    )


def preset_names() -> list[str]:
    """Names of the scenario presets shipped in the package."""
    return limits.packaged_names(PRESETS_FOLDER)


def _family_scenario(reference: str) -> Scenario:
    """The scenario of a suite family, ``suite:SUITE/FAMILY``, named after the family."""
    suite, family = parse_reference(reference)
    spec = suite.family(family)
    raw = load_scenario(spec).raw if isinstance(spec, str) else spec
    return parse_scenario({**raw, "name": family}, suite.family_source(family))


def load_scenario(spec: str | Path | dict | Scenario) -> Scenario:
    """A preset name, a suite family (``suite:SUITE/FAMILY``), a path to a scenario JSON
    file, a dict, or a Scenario."""
    if isinstance(spec, Scenario):
        return spec
    if isinstance(spec, dict):
        return parse_scenario(spec)
    text_spec = str(spec)
    if is_family_reference(text_spec):
        return _family_scenario(text_spec)
    data, path, shipped = limits.read_named_json(text_spec, PRESETS_FOLDER, "scenario preset", ScenarioError)
    return parse_scenario(data, text_spec if shipped else str(path))
