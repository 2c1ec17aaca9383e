"""CasADi SX functions and dense networks as ONNX graphs: the translator `bipedsym export --models` builds
every trained model's ONNX file with.

Every model of bipedsym is (analytic features: kinematics, contact geometry) -> dense network ->
(analytic output step). `Graph` holds one ONNX graph under construction, batched over N rows:

- `Graph.function` adds a CasADi SX function (`casadi.Function`: dense column inputs, column outputs,
  a structural zero a zero) by walking its instructions (`instruction_id`, `instruction_input`,
  `instruction_output`, `instruction_constant`): each scalar work variable becomes one (N, 1) tensor
  and each operation one ONNX node (`_UNARY`, `_BINARY`; comparisons and CasADi's logic as 0/1
  numbers, as CasADi has them), so the analytic parts are translated once, by one piece of code, for
  every model;
- `Graph.dense` adds a layer x W + b on (N, k) tensors (MatMul, Add, and Tanh or Relu);
- `Graph.model` closes the graph into an `onnx.ModelProto` of float32 or float64 throughout.

ONNX has no linear solve; a function that needs one (the physics' RK4 stages) is written out by
CasADi's own SX solve into scalar operations, which `Graph.function` translates like any other.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

#: ONNX's operator set and IR version of the models: what ONNX 1.12 (2022) and later read.
OPSET, IR_VERSION = 17, 8

_UNARY = {ca.OP_NEG: "Neg", ca.OP_SQRT: "Sqrt", ca.OP_SIN: "Sin", ca.OP_COS: "Cos", ca.OP_TAN: "Tan",
          ca.OP_ASIN: "Asin", ca.OP_ACOS: "Acos", ca.OP_ATAN: "Atan", ca.OP_EXP: "Exp", ca.OP_LOG: "Log",
          ca.OP_TANH: "Tanh", ca.OP_SINH: "Sinh", ca.OP_COSH: "Cosh", ca.OP_FABS: "Abs", ca.OP_FLOOR: "Floor",
          ca.OP_CEIL: "Ceil", ca.OP_SIGN: "Sign", ca.OP_ERF: "Erf", ca.OP_INV: "Reciprocal"}
_BINARY = {ca.OP_ADD: "Add", ca.OP_SUB: "Sub", ca.OP_MUL: "Mul", ca.OP_DIV: "Div", ca.OP_POW: "Pow",
           ca.OP_CONSTPOW: "Pow", ca.OP_FMIN: "Min", ca.OP_FMAX: "Max"}
_COMPARE = {ca.OP_LT: "Less", ca.OP_LE: "LessOrEqual", ca.OP_EQ: "Equal"}
_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


class Graph:
    """An ONNX graph being built, every tensor of `dtype` ("float32" or "float64") and N rows.

    `input(name, width)` declares an input (N, width); `function(f, args, tag)` adds an SX function on
    (N, k) tensors and returns its outputs as (N, k) tensor names; `dense` adds a layer;
    `output(name, tensor, width)` declares an output; `model(...)` returns the checked ModelProto."""

    def __init__(self, dtype: str):
        from onnx import TensorProto

        if dtype not in ("float32", "float64"):
            raise ValueError(f"dtype == {dtype!r}, must be 'float32' or 'float64'")
        self.dtype = np.dtype(dtype)
        self.elem = TensorProto.FLOAT if dtype == "float32" else TensorProto.DOUBLE
        self.nodes: list = []
        self.initializers: dict[str, Any] = {}
        self.inputs: list = []
        self.outputs: list = []
        self._count = 0
        self._constants: dict[tuple, str] = {}

    # -- the pieces ---------------------------------------------------------------------------------

    def _name(self, tag: str) -> str:
        self._count += 1
        return f"{tag}_{self._count}"

    def node(self, op: str, inputs: list[str], tag: str, **attrs) -> str:
        """One ONNX node `op` on `inputs`, returning its (one) output's name."""
        from onnx import helper

        out = self._name(tag)
        self.nodes.append(helper.make_node(op, inputs, [out], name=out, **attrs))
        return out

    def constant(self, value, dtype=None) -> str:
        """An initializer holding `value` (an array, or a number as shape (1,)), shared when repeated."""
        from onnx import numpy_helper

        a = np.asarray(value, dtype=dtype or self.dtype)
        a = a.reshape(1) if a.ndim == 0 else a
        key = (a.dtype.str, a.shape, a.tobytes())
        name = self._constants.get(key)
        if name is None:
            name = self._constants[key] = self._name("const")
            self.initializers[name] = numpy_helper.from_array(a, name=name)
        return name

    def input(self, name: str, width: int, doc: str = "") -> str:
        from onnx import helper

        self.inputs.append(helper.make_tensor_value_info(name, self.elem, ["N", int(width)], doc_string=doc))
        return name

    def output(self, name: str, tensor: str, width: int, doc: str = "") -> None:
        from onnx import helper

        self.nodes.append(helper.make_node("Identity", [tensor], [name], name=f"output_{name}"))
        self.outputs.append(helper.make_tensor_value_info(name, self.elem, ["N", int(width)], doc_string=doc))

    def columns(self, tensor: str, width: int, tag: str) -> list[str]:
        """The columns of an (N, width) tensor as (N, 1) tensors (one Split)."""
        from onnx import helper

        if width == 1:
            return [tensor]
        outs = [self._name(f"{tag}_col") for _ in range(width)]
        split = self.constant(np.ones(width, dtype=np.int64), np.int64)
        self.nodes.append(helper.make_node("Split", [tensor, split], outs, axis=1, name=self._name(f"{tag}_split")))
        return outs

    def concat(self, columns: list[str], tag: str) -> str:
        """(N, 1) tensors side by side, (N, len(columns))."""
        return columns[0] if len(columns) == 1 else self.node("Concat", columns, tag, axis=1)

    def dense(self, x: str, W, b, activation: str | None, tag: str) -> str:
        """x W + b on x (N, k), W (k, m), b (m,), then `activation` ("tanh", "relu" or None)."""
        y = self.node("Add", [self.node("MatMul", [x, self.constant(W)], f"{tag}_matmul"), self.constant(b)],
                      f"{tag}_bias")
        if activation is None:
            return y
        ops = {"tanh": "Tanh", "relu": "Relu"}
        if activation not in ops:
            raise ValueError(f"activation == {activation!r}, must be one of {sorted(ops)} or None")
        return self.node(ops[activation], [y], f"{tag}_{activation}")

    # -- a CasADi SX function -----------------------------------------------------------------------

    def function(self, f: ca.Function, args: list[str], tag: str) -> list[str]:
        """The outputs (N, size_out(i)) of the SX function `f` on the (N, size_in(i)) tensors `args`.

        Every input of f must be a dense column vector, every output a column vector (a structural zero
        is a zero); an operation with no ONNX counterpart here is refused, naming it."""
        if not f.is_a("SXFunction"):
            raise ValueError(f"{f.name()} is a {f.class_name()}; only SX functions are translated (expand it)")
        if len(args) != f.n_in():
            raise ValueError(f"{f.name()} takes {f.n_in()} inputs, got {len(args)}")
        for i in range(f.n_in()):
            if not f.sparsity_in(i).is_dense() or f.size2_in(i) != 1:
                raise ValueError(f"{f.name()}'s input {f.name_in(i)} must be a dense column vector")
        for i in range(f.n_out()):
            if f.size2_out(i) != 1:
                raise ValueError(f"{f.name()}'s output {f.name_out(i)} must be a column vector")
        cols: dict[int, list[str]] = {}
        work: dict[int, str] = {}
        out: list[list[str | None]] = [[None] * f.size1_out(i) for i in range(f.n_out())]
        # an output instruction names a nonzero of the output's sparsity; its row is where that nonzero lies
        rows = [f.sparsity_out(i).row() for i in range(f.n_out())]
        for k in range(f.n_instructions()):
            op, i_in, i_out = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
            if op == ca.OP_INPUT:
                if i_in[0] not in cols:
                    cols[i_in[0]] = self.columns(args[i_in[0]], f.size1_in(i_in[0]), f"{tag}_{f.name_in(i_in[0])}")
                work[i_out[0]] = cols[i_in[0]][i_in[1]]
            elif op == ca.OP_OUTPUT:
                out[i_out[0]][rows[i_out[0]][i_out[1]]] = work[i_in[0]]
            elif op == ca.OP_CONST:
                work[i_out[0]] = self.constant(f.instruction_constant(k))
            elif op == ca.OP_ASSIGN:
                work[i_out[0]] = work[i_in[0]]
            elif op in _UNARY:
                work[i_out[0]] = self.node(_UNARY[op], [work[i_in[0]]], tag)
            elif op in _BINARY:
                work[i_out[0]] = self.node(_BINARY[op], [work[i_in[0]], work[i_in[1]]], tag)
            elif op == ca.OP_SQ:
                work[i_out[0]] = self.node("Mul", [work[i_in[0]], work[i_in[0]]], tag)
            elif op == ca.OP_TWICE:
                work[i_out[0]] = self.node("Add", [work[i_in[0]], work[i_in[0]]], tag)
            elif op in _COMPARE:
                test = self.node(_COMPARE[op], [work[i_in[0]], work[i_in[1]]], tag)
                work[i_out[0]] = self.node("Cast", [test], tag, to=self.elem)
            elif op in (ca.OP_NE, ca.OP_NOT, ca.OP_AND, ca.OP_OR, ca.OP_IF_ELSE_ZERO):
                work[i_out[0]] = self._logic(op, [work[i] for i in i_in[:1 if op == ca.OP_NOT else 2]], tag)
            else:
                raise ValueError(f"{f.name()} uses the CasADi operation {_OP_NAMES.get(op, op)}, which has no ONNX "
                                 f"translation in bipedsym.pipeline.onnx_graph")
        result = []
        for i, column in enumerate(out):
            # structural zeros (the rows outside the output's sparsity, which no instruction writes) are zeros
            filled = [c if c is not None else self._zeros_like(args[0] if args else None, tag) for c in column]
            result.append(self.concat(filled, f"{tag}_{f.name_out(i)}"))
        return result

    def _logic(self, op: int, a: list[str], tag: str) -> str:
        """CasADi's logic on numbers: x != 0 is true; the result 1 or 0; if_else_zero(c, x) = c ? x : 0."""
        zero = self.constant(0.0)
        truth = [self.node("Not", [self.node("Equal", [x, zero], tag)], tag) for x in a]
        if op == ca.OP_IF_ELSE_ZERO:
            return self.node("Where", [truth[0], a[1], zero], tag)
        if op == ca.OP_NOT:
            test = self.node("Not", [truth[0]], tag)
        elif op == ca.OP_NE:
            test = self.node("Not", [self.node("Equal", a, tag)], tag)
        else:
            test = self.node("And" if op == ca.OP_AND else "Or", truth, tag)
        return self.node("Where", [test, self.constant(1.0), zero], tag)

    def _zeros_like(self, tensor: str | None, tag: str) -> str:
        if tensor is None:
            raise ValueError("a function without inputs has no batch size to fill its zeros with")
        first = self.node("Slice", [tensor, self.constant([0], np.int64), self.constant([1], np.int64),
                                    self.constant([1], np.int64)], tag)
        return self.node("Mul", [first, self.constant(0.0)], tag)

    # -- the whole model ------------------------------------------------------------------------------

    def model(self, name: str, doc: str, meta: dict[str, str], producer_version: str):
        """The graph as a checked `onnx.ModelProto` (`onnx.checker`, full check)."""
        import onnx
        from onnx import helper

        graph = helper.make_graph(self.nodes, name, self.inputs, self.outputs,
                                  initializer=list(self.initializers.values()), doc_string=doc)
        model = helper.make_model(graph, producer_name="bipedsym", producer_version=producer_version,
                                  opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION,
                                  doc_string=doc)
        helper.set_model_props(model, meta)
        onnx.checker.check_model(model, full_check=True)
        return model


def run(model_bytes: bytes, inputs: dict[str, np.ndarray], outputs: list[str], dtype: str) -> list[np.ndarray]:
    """The named outputs of an ONNX model on `inputs` (each cast to `dtype`), by onnxruntime on one CPU thread."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    session = ort.InferenceSession(model_bytes, options, providers=["CPUExecutionProvider"])
    return session.run(outputs, {k: np.ascontiguousarray(v, dtype=dtype) for k, v in inputs.items()})
