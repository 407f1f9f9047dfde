"""The exported inference graphs run at a fixed batch size by a small compiled executor.

A planner asks about one pose at a time. There ONNX Runtime's cost is its per-node
dispatch, while the arithmetic of one row takes a few microseconds: at 1-4 rows this
executor runs the classifier 4-8x and the flow 3-5x faster than ONNX Runtime, and no
well-kept engine measured came within 1.5x (``benchmarks/engines.py``, docs/engines.md).
This module lowersThis module lowers an ONNX graph, for one batch size, to a
program of seven primitive operations over one float32 arena, run in one call by
``_kernel.c``:

- every shape is resolved and every constant folded at lowering time (``Shape``,
  ``ConstantOfShape``, the weights' ``Slice`` of their packed tensors, ...);
- data movement (``Reshape``, ``Slice``, ``Gather`` with constant indices, ``Transpose``,
  ``Concat``, ``Split``, ``Expand``, broadcasting) costs nothing at run time: it is applied
  to the arrays of the values' arena addresses, and the consumers read through the
  resulting index tables;
- the rest maps to MAP (a copy through tables), UNARY, BINARY, WHERE, MATMUL (batched,
  optional bias), REDUCE and LAYERNORM.

The graph stays the one definition (the ``.onnx`` file exported from the torch module); a
graph with an operation outside this set raises :class:`UnsupportedGraphError`, and the
caller (:class:`pipeline.models.inference.Runner`) keeps ONNX Runtime for it. Numbers are
float32 like ONNX Runtime's, summed in another order, e^x by a polynomial (2.5 ulp): the
trained graphs' scores agree within 1e-5 (tests/graphexec/test_executor.py).

The scratch space is packed: a value's block is reused once no later record reads it, so a
program's arena is the largest set of values alive at once, not their sum.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np

from pipeline.extension import load_extension

REC = 24  # int32 fields per record (_kernel.c)
BLOCK_COLS = 16  # the matmul kernel's column block (_kernel.c: NB)
MAP, UNARY, BINARY, WHERE, MATMUL, REDUCE, LAYERNORM = range(1, 8)
UNARY_FN = {
    "Identity": 0,
    "Sqrt": 1,
    "Sigmoid": 2,
    "Tanh": 3,
    "Exp": 4,
    "Atan": 5,
    "Floor": 6,
    "Clip": 7,
    "Neg": 8,
    "Abs": 9,
    "Relu": 10,
    "Not": 12,
    "Log": 13,
    "Softplus": 14,
}
TO_BOOL = 11
BINARY_FN = {
    "Add": 0,
    "Sub": 1,
    "Mul": 2,
    "Div": 3,
    "Greater": 4,
    "GreaterOrEqual": 5,
    "Less": 6,
    "LessOrEqual": 7,
    "Equal": 8,
    "Max": 9,
    "Min": 10,
    "Pow": 11,
    "And": 12,
    "Or": 13,
}
COMPARISONS = {"Greater", "GreaterOrEqual", "Less", "LessOrEqual", "Equal", "And", "Or", "Not"}
REDUCE_FN = {
    "ReduceSum": 0,
    "ReduceMean": 1,
    "ReduceL2": 2,
    "ReduceMax": 3,
    "ReduceMin": 4,
    "ReduceLogSumExp": 5,
}
CONST = 1 << 40  # lowering-time addresses at or above this lie in the constant region
# the most elements one value, and all scratch together, may hold: checked from the declared
# shapes before anything is allocated (the exported graphs at 32 rows use under 1e5)
MAX_VALUE_ELEMENTS = 1 << 24
MAX_SCRATCH_ELEMENTS = 1 << 26


class UnsupportedGraphError(Exception):
    """The graph has an operation (or an operand) this executor does not run."""


def _kernel() -> ModuleType:
    """The built extension (:func:`pipeline.extension.load_extension`)."""
    return load_extension(_import, Path(__file__).with_name("_kernel.c"))


def _import() -> ModuleType:
    from pipeline.graphexec import _kernel

    return _kernel


@dataclass
class _Rt:
    """A value computed at run time: the (lowering-time) arena address of each element,
    shaped as the value; ``boolean`` for 0/1 values."""

    addr: np.ndarray
    boolean: bool = False


class _Builder:
    """Records, index tables and spaces of one program as it is lowered."""

    def __init__(self) -> None:
        self.records: list[list[int]] = []
        self.pool: list[tuple[np.ndarray, bool]] = []  # (int64 table, holds addresses)
        self.npool = 0
        self.consts: list[np.ndarray] = []
        self.nconst = 0
        self.scratch = 0
        self.weights: list[np.ndarray] = []
        self.nweights = 0
        self.blocks: list[tuple[int, int]] = []  # (start, size) of each scratch allocation
        self.touches: list[np.ndarray] = []  # per record: the scratch blocks it reads or writes
        self._touched: list[np.ndarray] = []

    def alloc(self, shape: tuple[int, ...]) -> np.ndarray:
        size = _bounded(shape, "a value")
        if self.scratch + size > MAX_SCRATCH_ELEMENTS:
            raise UnsupportedGraphError(
                f"the program's values exceed {MAX_SCRATCH_ELEMENTS:,} elements"
            )
        addr = np.arange(self.scratch, self.scratch + size, dtype=np.int64).reshape(shape)
        self.blocks.append((self.scratch, size))
        self.scratch += size
        return addr

    def touch(self, *addrs: np.ndarray) -> None:
        """The next record reads or writes these addresses (kept for the blocks' lifetimes)."""
        self._touched += [np.asarray(a).ravel() for a in addrs]

    def const(self, value: np.ndarray) -> np.ndarray:
        _bounded(np.shape(value), "a constant")
        v = np.ascontiguousarray(value, dtype=np.float32)
        addr = CONST + np.arange(self.nconst, self.nconst + v.size, dtype=np.int64)
        self.consts.append(v.ravel())
        self.nconst += v.size
        return addr.reshape(v.shape)

    def weight(self, value: np.ndarray) -> int:
        v = np.ascontiguousarray(value, dtype=np.float32).ravel()
        base = self.nweights
        self.weights.append(v)
        self.nweights += v.size
        return base

    def table(self, values: np.ndarray, addresses: bool) -> int:
        base = self.npool
        self.pool.append((np.asarray(values, dtype=np.int64).ravel(), addresses))
        self.npool += values.size
        return base

    def ref(self, addr: np.ndarray) -> list[int]:
        """(mode, base, table) reading addr's elements in order (C order)."""
        flat = addr.ravel()
        self._touched.append(flat)
        if flat.size == 0:
            return [0, 0, 0]
        if flat.size > 1 and (flat == flat[0]).all():
            return [1, int(flat[0]), 0]
        if self.contiguous(flat):
            return [0, int(flat[0]), 0]
        return [2, 0, self.table(flat, True)]

    def contiguous(self, flat: np.ndarray) -> bool:
        """Consecutive addresses inside one block (blocks move when the scratch is packed)."""
        if flat.size <= 1:
            return True
        if not (np.diff(flat) == 1).all():
            return False
        return flat[0] >= CONST or self._block_of(flat[:1])[0] == self._block_of(flat[-1:])[0]

    def emit(self, op: int, fn: int, n: int, g: int, out, a=None, b=None, c=None, extra=()) -> None:
        none = [-1, 0, 0]
        rec = [op, fn, n, g, *out, *(a or none), *(b or none), *(c or none)]
        rec += list(extra) + [0] * (REC - len(rec) - len(extra))
        self.records.append(rec)
        touched = np.concatenate(self._touched) if self._touched else np.zeros(0, np.int64)
        self.touches.append(np.unique(self._block_of(touched[touched < CONST])))
        self._touched = []

    def _block_of(self, addr: np.ndarray) -> np.ndarray:
        starts = np.array([b[0] for b in self.blocks], dtype=np.int64)
        return np.searchsorted(starts, addr, side="right") - 1

    def _pack(self, live: set[int]) -> tuple[np.ndarray, int]:
        """New start of every block, reusing the space of blocks no later record touches
        (first fit over the free intervals); ``live`` blocks (inputs, outputs) are never
        freed. Returns (new starts, scratch size)."""
        nb = len(self.blocks)
        first = np.full(nb, len(self.records), dtype=np.int64)
        last = np.full(nb, -1, dtype=np.int64)
        for r, blks in enumerate(self.touches):
            first[blks] = np.minimum(first[blks], r)
            last[blks] = np.maximum(last[blks], r)
        for b in live:
            first[b], last[b] = -1, len(self.records)
        new = np.zeros(nb, dtype=np.int64)
        free: list[tuple[int, int]] = []  # (start, size)
        active: list[int] = []
        top = 0
        for b in sorted(range(nb), key=lambda i: (first[i], i)):
            for a in [a for a in active if last[a] < first[b]]:
                active.remove(a)
                free.append((int(new[a]), self.blocks[a][1]))
            free = _merged(free)
            size = self.blocks[b][1]
            slot = next((k for k, (_, sz) in enumerate(free) if sz >= size), None)
            if slot is None:
                new[b], top = top, top + size
            else:
                start, sz = free.pop(slot)
                new[b] = start
                if sz > size:
                    free.append((start + size, sz - size))
            active.append(b)
        return new, top

    def finish(self, live: np.ndarray) -> tuple:
        """The relocated spaces: (prog, init, arena size, weights, pool, the relocation of a
        lowering-time address), constants first, then the scratch space packed by
        :meth:`_pack` (``live``: addresses of the inputs and outputs)."""
        nconst = self.nconst
        new, scratch = self._pack(set(self._block_of(live[live < CONST]).tolist()))
        starts = np.array([b[0] for b in self.blocks] or [0], dtype=np.int64)
        new = new if len(new) else np.zeros(1, np.int64)

        def reloc(a: int | np.ndarray):
            a = np.asarray(a, dtype=np.int64)
            blk = np.clip(np.searchsorted(starts, a, side="right") - 1, 0, None)
            return np.where(a >= CONST, a - CONST, nconst + new[blk] + (a - starts[blk]))

        prog = np.array(self.records, dtype=np.int64).reshape(-1, REC)
        for i, rec in enumerate(self.records):
            # the operands' base fields (out, a, b, c); MATMUL's b may lie in the weights
            base_fields = (5, 8, 11, 14) if rec[0] != MATMUL or rec[19] == 0 else (5, 8, 14)
            for f in base_fields:
                mode = rec[f - 1]
                if mode in (0, 1):
                    prog[i, f] = reloc(rec[f])
        pool = [reloc(t) if is_addr else t for t, is_addr in self.pool]
        pool_arr = np.concatenate(pool) if pool else np.zeros(0, np.int64)
        init = np.concatenate(self.consts) if self.consts else np.zeros(0, np.float32)
        weights = np.concatenate(self.weights) if self.weights else np.zeros(0, np.float32)
        if max(int(prog.max(initial=0)), int(pool_arr.max(initial=0)), nconst + scratch) >= 2**31:
            raise UnsupportedGraphError("program too large for 32-bit addresses")
        return (
            prog.astype(np.int32),
            init.astype(np.float32),
            nconst + scratch,
            weights.astype(np.float32),
            pool_arr.astype(np.int32),
            reloc,
        )


def _bounded(shape, what: str) -> int:
    """The element count of ``shape``, or :class:`UnsupportedGraphError` when it is negative
    or over :data:`MAX_VALUE_ELEMENTS` (computed in Python integers: no overflow)."""
    dims = [int(d) for d in shape]
    size = 1
    for d in dims:
        if d < 0:
            raise UnsupportedGraphError(f"{what} of shape {dims}: a negative dimension")
        size *= d
    if size > MAX_VALUE_ELEMENTS:
        raise UnsupportedGraphError(
            f"{what} of shape {dims}: {size:,} elements exceed the limit {MAX_VALUE_ELEMENTS:,}"
        )
    return size


def _merged(free: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Free intervals (start, size) sorted, adjacent ones joined."""
    out: list[tuple[int, int]] = []
    for start, size in sorted(free):
        if out and out[-1][0] + out[-1][1] == start:
            out[-1] = (out[-1][0], out[-1][1] + size)
        else:
            out.append((start, size))
    return out


def _float_bits(x: float) -> int:
    return int(np.array([x], np.float32).view(np.int32)[0])


@dataclass(frozen=True)
class _Node:
    op: str
    inputs: list[str]
    outputs: list[str]
    attrs: dict


class _Lowering:
    """One graph lowered at a fixed batch size (see the module docstring)."""

    def __init__(self, model, rows: int):
        from onnx import helper, numpy_helper

        self.b = _Builder()
        self.values: dict[str, np.ndarray | _Rt] = {"": None}
        g = model.graph
        for t in g.initializer:
            self.values[t.name] = numpy_helper.to_array(t)
        self.inputs = []
        batch_dims = set()  # the symbolic dims: the batch alone is fixed by ``rows``
        for vi in g.input:
            if vi.name in self.values:
                continue
            tt = vi.type.tensor_type
            if tt.elem_type != 1:  # FLOAT
                raise UnsupportedGraphError(f"input {vi.name} is not float32")
            dims = list(tt.shape.dim)
            batch_dims |= {d.dim_param for d in dims if not d.HasField("dim_value")}
            if len(batch_dims) > 1 or any(not d.HasField("dim_value") for d in dims[1:]):
                raise UnsupportedGraphError(f"input {vi.name}: a symbolic dim besides the batch")
            shape = tuple(d.dim_value if d.HasField("dim_value") else rows for d in dims)
            self.values[vi.name] = _Rt(self.b.alloc(shape))
            self.inputs.append((vi.name, shape))
        self.nodes = [
            _Node(
                n.op_type,
                list(n.input),
                list(n.output),
                {a.name: helper.get_attribute_value(a) for a in n.attribute},
            )
            for n in g.node
        ]
        self.domain_ok = all(n.domain in ("", "ai.onnx") for n in g.node)
        self.output_names = [o.name for o in g.output]

    def lower(self) -> None:
        if not self.domain_ok:
            raise UnsupportedGraphError("operations outside the default ONNX domain")
        for node in self.nodes:
            outs = self.node(node)
            for name, v in zip(node.outputs, outs, strict=False):
                self.values[name] = v

    # -- helpers ------------------------------------------------------------------------
    def arg(self, name: str):
        if name not in self.values:
            raise UnsupportedGraphError(
                f"{name} is used before it is computed (nodes out of order)"
            )
        return self.values[name]

    def addr(self, v) -> np.ndarray:
        """A value's addresses (a constant is placed in the constant region)."""
        return v.addr if isinstance(v, _Rt) else self.b.const(v)

    def contiguous(self, v: _Rt) -> _Rt:
        """v, or a copy of it in one block of consecutive addresses."""
        flat = v.addr.ravel()
        if self.b.contiguous(flat) and (flat.size == 0 or flat[0] < CONST):
            return v
        out = self.b.alloc(v.addr.shape)
        self.b.emit(MAP, 0, flat.size, 0, self.b.ref(out), self.b.ref(v.addr))
        return _Rt(out, v.boolean)

    # -- nodes --------------------------------------------------------------------------
    def node(self, n: _Node) -> list:
        if n.op == "Constant":
            from onnx import numpy_helper

            if "value" not in n.attrs:
                raise UnsupportedGraphError("Constant without a tensor value")
            return [numpy_helper.to_array(n.attrs["value"])]
        args = [self.arg(i) for i in n.inputs]
        if n.op == "Shape":
            shape = np.array(np.shape(args[0].addr if isinstance(args[0], _Rt) else args[0]))
            return [shape[n.attrs.get("start", 0) : n.attrs.get("end", None)].astype(np.int64)]
        if n.op in _MOVES:
            return _MOVES[n.op](self, n, args)
        if not any(isinstance(a, _Rt) for a in args):
            return _fold(n, args)
        if n.op in BINARY_FN or n.op in UNARY_FN or n.op == "Where":
            return [self.elementwise(n, args)]
        if n.op == "Cast":
            return [self.cast(n, args[0])]
        if n.op in ("MatMul", "Gemm"):
            return [self.matmul(n, args)]
        if n.op in REDUCE_FN:
            return [self.reduce(n, args)]
        if n.op == "LayerNormalization":
            return self.layernorm(n, args)
        raise UnsupportedGraphError(f"operation {n.op}")

    def elementwise(self, n: _Node, args: list) -> _Rt:
        params = (0, 0)
        if n.op == "Clip":
            lo = float(args[1]) if len(args) > 1 and args[1] is not None else -np.inf
            hi = float(args[2]) if len(args) > 2 and args[2] is not None else np.inf
            if isinstance(args[1] if len(args) > 1 else None, _Rt) or isinstance(
                args[2] if len(args) > 2 else None, _Rt
            ):
                raise UnsupportedGraphError("Clip with run-time bounds")
            args, params = args[:1], (_float_bits(lo), _float_bits(hi))
        addrs = [self.addr(a) for a in args]
        shape = np.broadcast_shapes(*(a.shape for a in addrs))
        out = self.b.alloc(shape)
        refs = [self.b.ref(np.broadcast_to(a, shape)) for a in addrs]
        size = int(np.prod(shape, dtype=np.int64))
        if n.op == "Where":
            self.b.emit(WHERE, 0, size, 0, self.b.ref(out), *refs)
            return _Rt(out, all(isinstance(a, _Rt) and a.boolean for a in args[1:]))
        if n.op in BINARY_FN:
            self.b.emit(BINARY, BINARY_FN[n.op], size, 0, self.b.ref(out), *refs)
        else:
            extra = (0, 0, 0, 0, *params)
            self.b.emit(UNARY, UNARY_FN[n.op], size, 0, self.b.ref(out), refs[0], extra=extra)
        return _Rt(out, n.op in COMPARISONS)

    def cast(self, n: _Node, v: _Rt) -> _Rt:
        to = n.attrs["to"]
        if to == 1:  # FLOAT: bools are stored as 0/1 already
            return _Rt(v.addr, False)
        if to == 9:  # BOOL
            if v.boolean:
                return v
            out = self.b.alloc(v.addr.shape)
            self.b.emit(UNARY, TO_BOOL, out.size, 0, self.b.ref(out), self.b.ref(v.addr))
            return _Rt(out, True)
        raise UnsupportedGraphError(f"Cast to ONNX type {to} at run time")

    def matmul(self, n: _Node, args: list) -> _Rt:
        a, bm = args[0], args[1]
        bias = args[2] if len(args) > 2 else None
        if n.op == "Gemm":
            alpha, beta = n.attrs.get("alpha", 1.0), n.attrs.get("beta", 1.0)
            if n.attrs.get("transA", 0):
                a = _transpose(a, (1, 0))
            if n.attrs.get("transB", 0):
                bm = _transpose(bm, (1, 0))
            if alpha != 1.0:
                if isinstance(bm, _Rt):
                    raise UnsupportedGraphError("Gemm alpha with a run-time B")
                bm = bm * np.float32(alpha)
            if bias is not None and beta != 1.0:
                if isinstance(bias, _Rt):
                    raise UnsupportedGraphError("Gemm beta with a run-time C")
                bias = bias * np.float32(beta)
        if not isinstance(a, _Rt):
            raise UnsupportedGraphError(
                "MatMul with a constant left operand and a run-time right one"
            )
        a = self.contiguous(a)
        ashape, bshape = a.addr.shape, np.shape(bm.addr if isinstance(bm, _Rt) else bm)
        squeeze_a, squeeze_b = len(ashape) == 1, len(bshape) == 1
        a2 = a.addr.reshape((1, *ashape)) if squeeze_a else a.addr
        if isinstance(bm, _Rt):
            bm = self.contiguous(bm)
            barr, bspace = bm.addr, 0
        else:
            barr, bspace = np.asarray(bm, np.float32), 1
        b2 = barr.reshape((*bshape, 1)) if squeeze_b else barr
        M, K = a2.shape[-2:]
        K2, N = b2.shape[-2:]
        if K != K2:
            raise UnsupportedGraphError("MatMul shapes")
        batch = np.broadcast_shapes(a2.shape[:-2], b2.shape[:-2])
        nb = int(np.prod(batch, dtype=np.int64))
        a_off = _batch_offsets(a2.shape[:-2], batch) * (M * K)
        # constant weights: columns padded with zeros to a multiple of the kernel's block
        # (_kernel.c: NB), so the last ones run as a whole block
        ldb = -(-N // BLOCK_COLS) * BLOCK_COLS if bspace == 1 else N
        if ldb != N:
            b2 = np.concatenate([b2, np.zeros((*b2.shape[:-1], ldb - N), np.float32)], axis=-1)
        b_off = _batch_offsets(b2.shape[:-2], batch) * (K * ldb)
        out = self.b.alloc((*batch, M, N))
        c_off = np.arange(nb, dtype=np.int64) * (M * N)
        a_base = int(a2.ravel()[0])
        b_base = int(b2.ravel()[0]) if bspace == 0 else self.b.weight(b2)
        bias_ref = None
        if _is_row(bias, N):  # one row of N, added to every row inside the kernel
            row = np.concatenate([np.ravel(bias), np.zeros(ldb - N, np.float32)])
            bias_ref, bias = [0, int(self.b.const(row)[0]), 0], None
        tab = self.b.table(np.stack([a_off, b_off, c_off], 1), False)
        self.b.touch(a2, out, *([b2] if bspace == 0 else []))
        self.b.emit(
            MATMUL,
            0,
            nb,
            M,
            [0, int(out.ravel()[0]), 0],
            [0, a_base, 0],
            [0, b_base, 0],
            bias_ref,
            extra=(K, N, tab, bspace, ldb),
        )
        shape = (*batch, M, N)
        if squeeze_a:
            shape = (*batch, N) if not squeeze_b else batch
        elif squeeze_b:
            shape = (*batch, M)
        res = _Rt(out.reshape(shape))
        if bias is not None:  # a bias that is not one row of N: added after
            res = self.elementwise(_Node("Add", [], [], {}), [res, bias])
        return res

    def reduce(self, n: _Node, args: list) -> _Rt:
        v = args[0]
        nd = v.addr.ndim
        axes = n.attrs.get("axes")
        if axes is None and len(args) > 1 and args[1] is not None:
            if isinstance(args[1], _Rt):
                raise UnsupportedGraphError("run-time reduction axes")
            axes = list(np.asarray(args[1]).ravel())
        if not axes:
            if n.attrs.get("noop_with_empty_axes", 0):
                return v
            axes = list(range(nd))
        red = sorted({int(a) % nd for a in axes})
        keep = [i for i in range(nd) if i not in red]
        t = v.addr.transpose(keep + red)
        g = int(np.prod([v.addr.shape[i] for i in red], dtype=np.int64))
        nout = t.size // g if g else 0
        shape = tuple(1 if i in red else v.addr.shape[i] for i in range(nd))
        if not n.attrs.get("keepdims", 1):
            shape = tuple(v.addr.shape[i] for i in keep)
        out = self.b.alloc(shape)
        self.b.emit(
            REDUCE, REDUCE_FN[n.op], nout, g, self.b.ref(out), self.b.ref(t.reshape(nout, g))
        )
        return _Rt(out)

    def layernorm(self, n: _Node, args: list) -> list:
        x, scale = args[0], args[1]
        bias = args[2] if len(args) > 2 else None
        if len([o for o in n.outputs if o]) > 1 or isinstance(scale, _Rt) or isinstance(bias, _Rt):
            raise UnsupportedGraphError(
                "LayerNormalization with statistics outputs or run-time weights"
            )
        x = self.contiguous(x)
        axis = n.attrs.get("axis", -1) % x.addr.ndim
        w = int(np.prod(x.addr.shape[axis:], dtype=np.int64))
        rows = x.addr.size // w
        out = self.b.alloc(x.addr.shape)
        s = self.b.const(np.broadcast_to(scale, x.addr.shape[axis:]).ravel())
        bref = None
        if bias is not None:
            bref = [0, int(self.b.const(np.broadcast_to(bias, x.addr.shape[axis:]).ravel())[0]), 0]
        eps = _float_bits(n.attrs.get("epsilon", 1e-5))
        self.b.touch(x.addr, out)
        self.b.emit(
            LAYERNORM,
            0,
            rows,
            w,
            [0, int(out.ravel()[0]), 0],
            [0, int(x.addr.ravel()[0]), 0],
            [0, int(s[0]), 0],
            bref,
            extra=(0, 0, 0, 0, eps),
        )
        return [_Rt(out)]


def _is_row(bias, n: int) -> bool:
    """bias is a constant (N,) or (1, N)."""
    if bias is None or isinstance(bias, _Rt) or np.size(bias) != n:
        return False
    return np.ndim(bias) == 1 or (np.ndim(bias) == 2 and np.shape(bias)[0] == 1)


def _batch_offsets(shape: tuple[int, ...], batch: tuple[int, ...]) -> np.ndarray:
    """Index of each broadcast batch item in an operand's own batch dims (flat, C order)."""
    n = int(np.prod(shape, dtype=np.int64))
    idx = np.arange(n, dtype=np.int64).reshape(shape) if shape else np.zeros((), np.int64)
    return np.broadcast_to(idx, batch).ravel()


# -- data movement: the same function on constants (values) and run-time values (addresses)


def _apply(v, fn):
    if isinstance(v, _Rt):
        return _Rt(fn(v.addr), v.boolean)
    return fn(np.asarray(v))


def _transpose(v, perm):
    return _apply(v, lambda a: a.transpose(perm))


def _reshape(lo, n, args):
    shape = [int(s) for s in np.asarray(args[1]).ravel()]
    src = np.shape(args[0].addr if isinstance(args[0], _Rt) else args[0])
    if not n.attrs.get("allowzero", 0):
        shape = [src[i] if s == 0 else s for i, s in enumerate(shape)]
    return [_apply(args[0], lambda a: a.reshape(shape))]


def _axes(n, args, nd):
    axes = n.attrs.get("axes")
    if axes is None and len(args) > 1 and args[1] is not None:
        axes = np.asarray(args[1]).ravel().tolist()
    return None if axes is None else sorted(int(a) % nd for a in axes)


def _unsqueeze(lo, n, args):
    raw = n.attrs.get("axes")
    raw = np.asarray(args[1] if raw is None else raw).ravel().tolist()
    nd = np.ndim(args[0].addr if isinstance(args[0], _Rt) else args[0]) + len(raw)
    axes = tuple(sorted(int(a) % nd for a in raw))
    return [_apply(args[0], lambda a: np.expand_dims(a, axes))]


def _squeeze(lo, n, args):
    nd = np.ndim(args[0].addr if isinstance(args[0], _Rt) else args[0])
    axes = _axes(n, args, nd)
    return [_apply(args[0], lambda a: np.squeeze(a, None if axes is None else tuple(axes)))]


def _flatten(lo, n, args):
    def f(a):
        ax = n.attrs.get("axis", 1) % (a.ndim or 1) if a.ndim else 0
        return a.reshape(int(np.prod(a.shape[:ax], dtype=np.int64)), -1)

    return [_apply(args[0], f)]


def _slice(lo, n, args):
    data = args[0]
    nd = np.ndim(data.addr if isinstance(data, _Rt) else data)
    starts, ends = (np.asarray(a).ravel().tolist() for a in args[1:3])
    axes = np.asarray(args[3]).ravel().tolist() if len(args) > 3 and args[3] is not None else None
    steps = np.asarray(args[4]).ravel().tolist() if len(args) > 4 and args[4] is not None else None
    axes = axes if axes is not None else list(range(len(starts)))
    steps = steps or [1] * len(starts)
    sl = [slice(None)] * nd
    for s, e, ax, st in zip(starts, ends, axes, steps, strict=True):
        sl[int(ax) % nd] = slice(int(s), int(e), int(st))
    return [_apply(data, lambda a: a[tuple(sl)])]


def _gather(lo, n, args):
    if isinstance(args[1], _Rt):
        raise UnsupportedGraphError("Gather with run-time indices")
    idx = np.asarray(args[1]).astype(np.int64)
    return [_apply(args[0], lambda a: np.take(a, idx, axis=n.attrs.get("axis", 0)))]


def _transpose_node(lo, n, args):
    perm = n.attrs.get("perm")
    return [_apply(args[0], lambda a: a.transpose(perm) if perm is not None else a.T)]


def _concat(lo, n, args):
    axis = n.attrs["axis"]
    if not any(isinstance(a, _Rt) for a in args):
        return [np.concatenate([np.asarray(a) for a in args], axis=axis)]
    boolean = all(isinstance(a, _Rt) and a.boolean for a in args)
    return [_Rt(np.concatenate([lo.addr(a) for a in args], axis=axis), boolean)]


def _split(lo, n, args):
    data, axis = args[0], n.attrs.get("axis", 0)
    dim = np.shape(data.addr if isinstance(data, _Rt) else data)[axis]
    if len(args) > 1 and args[1] is not None:
        sizes = np.asarray(args[1]).ravel().tolist()
    elif "split" in n.attrs:
        sizes = list(n.attrs["split"])
    else:
        k = len(n.outputs)
        sizes = [-(-dim // k)] * (k - 1) + [dim - (k - 1) * -(-dim // k)]
    cuts = np.cumsum(sizes)[:-1].tolist()
    parts = np.split(np.arange(dim), cuts)
    return [_apply(data, lambda a, p=p: np.take(a, p, axis=axis)) for p in parts]


def _expand(lo, n, args):
    shape = np.asarray(args[1]).ravel().tolist()

    def f(a):
        _bounded(_broadcast_shape(a.shape, shape), "Expand's output")
        return np.broadcast_to(a, np.broadcast_shapes(a.shape, tuple(shape)))

    return [_apply(args[0], f)]


def _broadcast_shape(a: tuple[int, ...], b: list[int]) -> tuple[int, ...]:
    try:
        return np.broadcast_shapes(a, tuple(int(d) for d in b))
    except ValueError:
        raise UnsupportedGraphError(
            f"Expand of {list(a)} to {b}: shapes do not broadcast"
        ) from None


def _identity(lo, n, args):
    return [args[0]]


def _constant_of_shape(lo, n, args):
    from onnx import numpy_helper

    value = n.attrs.get("value")
    fill = numpy_helper.to_array(value) if value is not None else np.zeros(1, np.float32)
    shape = np.asarray(args[0]).astype(np.int64).ravel().tolist()
    _bounded(shape, "ConstantOfShape's output")
    return [np.full(shape, fill.ravel()[0], fill.dtype)]


_MOVES = {
    "Reshape": _reshape,
    "Unsqueeze": _unsqueeze,
    "Squeeze": _squeeze,
    "Flatten": _flatten,
    "Slice": _slice,
    "Gather": _gather,
    "Transpose": _transpose_node,
    "Concat": _concat,
    "Split": _split,
    "Expand": _expand,
    "Identity": _identity,
    "ConstantOfShape": _constant_of_shape,
}


_NUMPY_FOLDS = {"MatMul": np.matmul, "Add": np.add, "Sub": np.subtract, "Mul": np.multiply}

# Every ONNX operation the executor runs (opset 17); a graph with any other stays on ONNX
# Runtime. tests/graphexec/test_executor.py runs each against ONNX Runtime.
SUPPORTED_OPS = frozenset(
    {"Constant", "Shape", "Where", "Cast", "MatMul", "Gemm", "LayerNormalization", "Clip"}
    | set(UNARY_FN)
    | set(BINARY_FN)
    | set(REDUCE_FN)
    | set(_MOVES)
)


def _fold(n: _Node, args: list) -> list:
    """A node of constants, evaluated now: in NumPy for float arithmetic (the weights'
    products), else by ONNX's reference implementation."""
    fn = _NUMPY_FOLDS.get(n.op)
    if fn is not None and all(np.asarray(a).dtype == np.float32 for a in args):
        return [fn(*args).astype(np.float32)]
    from onnx import helper
    from onnx.reference import ReferenceEvaluator

    names = [f"i{k}" if a is not None else "" for k, a in enumerate(args)]
    node = helper.make_node(n.op, names, [f"o{k}" for k in range(len(n.outputs))], **n.attrs)
    feeds = {nm: np.asarray(a) for nm, a in zip(names, args, strict=True) if nm}
    try:
        return list(ReferenceEvaluator(node).run(None, feeds))
    except Exception as e:  # the reference implementation raises its own types
        raise UnsupportedGraphError(f"cannot fold {n.op}: {e}") from None


class Program:
    """One graph (ONNX bytes) compiled for ``rows`` rows: ``run(feeds)`` returns its outputs
    in the graph's order, as ONNX Runtime's ``run(None, feeds)`` does. Feeds are float32
    (rows, ...) arrays named as the graph's inputs. Raises :class:`UnsupportedGraphError` for a graph
    outside the executor's operations."""

    def __init__(self, data: bytes, rows: int, shared: dict | None = None):
        """``shared``: a dict kept by the caller across the programs of one graph, so they
        hold one copy of its weights (the kernel keeps a reference, not a copy)."""
        import onnx

        try:
            lo = _Lowering(onnx.load_from_string(data), rows)
            lo.lower()
        except UnsupportedGraphError:
            raise
        except (IndexError, ValueError, TypeError, KeyError, MemoryError) as e:
            # a malformed graph (indices out of range, shapes that do not meet): not ours to run
            raise UnsupportedGraphError(f"malformed graph ({type(e).__name__}: {e})") from None
        outs = []
        for name in lo.output_names:
            v = lo.values[name]
            if not isinstance(v, _Rt):
                raise UnsupportedGraphError(f"output {name} is a constant")
            outs.append((name, lo.contiguous(v)))
        live = np.concatenate(
            [lo.values[nm].addr.ravel() for nm, _ in lo.inputs] + [v.addr.ravel() for _, v in outs]
        )
        prog, init, arena, weights, pool, reloc = lo.b.finish(live)
        if shared is not None:
            known = shared.get("weights")
            if known is not None and np.array_equal(known, weights):
                weights = known
            shared["weights"] = weights
        weights.setflags(write=False)
        self.weights = weights
        ins = tuple(
            (int(reloc(int(lo.values[nm].addr.ravel()[0]))), int(np.prod(sh)))
            for nm, sh in lo.inputs
        )
        out_specs = tuple(
            (int(reloc(int(v.addr.ravel()[0]))) if v.addr.size else 0, int(v.addr.size), v.boolean)
            for _, v in outs
        )
        self.rows = rows
        self.input_names = [nm for nm, _ in lo.inputs]
        self.output_names = [nm for nm, _ in outs]
        self._shapes = [(v.addr.shape, np.bool_ if v.boolean else np.float32) for _, v in outs]
        self.arena_floats, self.records = int(arena), len(prog)
        self._run = _kernel().run
        self._program = _kernel().prepare(prog, init, int(arena), weights, pool, ins, out_specs)

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        ins = tuple(np.ascontiguousarray(feeds[nm], dtype=np.float32) for nm in self.input_names)
        outs = [np.empty(shape, dtype) for shape, dtype in self._shapes]
        self._run(self._program, ins, tuple(outs))
        return outs
