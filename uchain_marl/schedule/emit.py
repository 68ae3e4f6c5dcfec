"""What the stages' C and ONNX emitters share: float literals (``deploy.codegen``'s), state
slots, a graph builder.

C: the generated ``uchain_policy.c`` evaluates in float32; a stage's state is one slot of
the relay's ``float policy_state[UCHAIN_POLICY_STATE_SIZE]`` (``uchain_step.h``), indexed
by ``UCHAIN_POLICY_STATE_<NAME>`` (:func:`c_state_defines` writes them into
``uchain_config.h``). ONNX: a stage's state is a graph input ``NAME`` (N, 1) and an output
``NAME_next`` (:func:`next_state`) that the caller feeds back on the next step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..deploy.codegen import c_float as c_float  # the one writer of float literals (finite float32)
from ..sim.observation import OBS_INDEX


def c_clip(value: str, low: str, high: str) -> str:
    """A C expression: ``value`` clipped to [low, high] (all C expressions without side effects)."""
    return f"{value} < {low} ? {low} : ({value} > {high} ? {high} : {value})"


def c_state(name: str) -> str:
    """The C lvalue of the per-relay state ``name`` in ``uchain_policy_act``."""
    return f"state->policy_state[UCHAIN_POLICY_STATE_{name.upper()}]"


def c_state_defines(names: Sequence[str]) -> str:
    """``uchain_config.h``'s state slots: one index per name, and the array's size (at least 1:
    C has no empty arrays)."""
    lines = [f"#define UCHAIN_POLICY_STATE_{name.upper()} {k}\n" for k, name in enumerate(names)]
    return "".join(lines) + f"#define UCHAIN_POLICY_STATE_SIZE {max(len(names), 1)}\n"


def next_state(name: str) -> str:
    """The ONNX output that carries the state ``name`` to the next step."""
    return f"{name}_next"


class OnnxGraph:
    """The nodes and constants of an ONNX graph being built, in float32.

    Constants are named and may be asked for again with the same value (shared ``zero``,
    ``one``); an observation field is gathered once per observation tensor. A name given
    to two different tensors is refused (ONNX graphs assign each name once).
    """

    def __init__(self) -> None:
        from onnx import TensorProto, helper, numpy_helper

        self._helper, self._numpy_helper, self._float = helper, numpy_helper, TensorProto.FLOAT
        self.nodes: list[Any] = []
        self.initializers: list[Any] = []
        self._constants: dict[str, np.ndarray] = {}
        self._fields: dict[tuple[str, str], str] = {}
        self._outputs: set[str] = set()

    def _claim(self, name: str) -> None:
        if name in self._outputs or name in self._constants:
            raise ValueError(f"ONNX tensor {name!r}: named twice")
        self._outputs.add(name)

    def const(self, name: str, value: Any) -> str:
        """A constant tensor ``name`` (float32 scalars: pass np.float32); returns the name."""
        array = np.asarray(value)
        known = self._constants.get(name)
        if known is not None:
            if known.dtype != array.dtype or known.shape != array.shape or not np.array_equal(known, array):
                raise ValueError(f"ONNX constant {name!r}: asked for with two different values")
            return name
        self._claim(name)
        self._constants[name] = array
        self.initializers.append(self._numpy_helper.from_array(array, name))
        return name

    def scalar(self, name: str, value: float) -> str:
        """A float32 scalar constant."""
        return self.const(name, np.float32(value))

    def node(self, op: str, inputs: Sequence[str], output: str, **attributes: Any) -> str:
        """One node with one output; returns the output's name."""
        self._claim(output)
        self.nodes.append(self._helper.make_node(op, list(inputs), [output], **attributes))
        return output

    def to_float(self, value: str, output: str) -> str:
        """A boolean tensor as 0.0 / 1.0."""
        return self.node("Cast", [value], output, to=self._float)

    def field(self, obs: str, name: str) -> str:
        """The observation field ``name`` of the observations ``obs`` (N, OBS_SIZE), as (N, 1)."""
        key = (obs, name)
        if key not in self._fields:
            index = self.const(f"{name}_index", np.array([OBS_INDEX[name]], np.int64))
            self._fields[key] = self.node("Gather", [obs, index], f"{obs}_{name}", axis=1)
        return self._fields[key]

    def float_input(self, name: str, width: int) -> Any:
        """A float32 graph input or output (batch, width)."""
        return self._helper.make_tensor_value_info(name, self._float, ["batch", width])
