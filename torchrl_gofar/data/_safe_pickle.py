"""The restricted unpickler of imported GoFAR / WGCSL buffers: no code, no bomb, no deep nest.

A pickle is a program for a stack machine; an untrusted one can name any
global (code execution), declare byte strings of any length, nest containers
deep enough that hashing or printing them overflows the C stack (a 200 KB
pickle of a tuple nested 200,000 deep segfaults as a dict key), or call an
allowed constructor with a huge size (``bytearray(2**44)``). Before
:class:`RestrictedUnpickler` builds anything, the opcodes are walked over the
file's bytes in memory (:func:`_scan_pickle`):

- every declared length must be present in the file (``pickletools.genops``
  reads at most what is there);
- the stack is simulated with one node per container or call, and its
  references: nesting deeper than :data:`PICKLE_MAX_DEPTH`, a reference cycle,
  a tree (shared references counted each time) larger than about 16 nodes per
  byte of the file, or a memo index far beyond the entries stored, is refused.

Then only the globals of :data:`_ALLOWED_GLOBALS` resolve, each to a guard that
checks its arguments before numpy or Python allocates anything, within a
budget of twice the file's size (+1 MiB): arrays are rebuilt only from bytes
(or, for object arrays, a list) of exactly their declared size, with a dtype
re-created from its plain description (never from a crafted dtype state), and
``numpy.ndarray`` itself cannot be called. Every refusal is a
:class:`~torchrl_gofar.data.dataset.DatasetError`; a forbidden global is a
``pickle.UnpicklingError``.
"""

from __future__ import annotations

import _compat_pickle
import collections
import importlib
import io
import pickle
import pickletools
import re
import reprlib
from collections.abc import Callable
from typing import Any, BinaryIO

import numpy as np

from torchrl_gofar.data.dataset import DatasetError

__all__ = ["PICKLE_MAX_DEPTH", "RestrictedUnpickler"]

#: how deep containers may nest in an imported pickle (a GoFAR buffer nests 4 levels)
PICKLE_MAX_DEPTH = 64

_MARK = -2  # a MARK on the simulated stack
_LEAF = -1  # a scalar, a string or a global: holds no reference
_MEMO_SLACK = 1024  # how far past the stored entries a memo index may point

_LEAVES = frozenset(
    "INT BININT BININT1 BININT2 LONG LONG1 LONG4 STRING BINSTRING SHORT_BINSTRING BINBYTES "
    "SHORT_BINBYTES BINBYTES8 BYTEARRAY8 NEXT_BUFFER NONE NEWTRUE NEWFALSE UNICODE "
    "SHORT_BINUNICODE BINUNICODE BINUNICODE8 FLOAT BINFLOAT GLOBAL EXT1 EXT2 EXT4 PERSID".split()
)
_EMPTY = frozenset({"EMPTY_LIST", "EMPTY_TUPLE", "EMPTY_DICT", "EMPTY_SET"})
_FROM_MARK = frozenset({"LIST", "TUPLE", "DICT", "FROZENSET", "INST", "OBJ"})
_FROM_TOP = {"TUPLE1": 1, "TUPLE2": 2, "TUPLE3": 3, "REDUCE": 2, "NEWOBJ": 2, "NEWOBJ_EX": 3}
_ADD_FROM_MARK = frozenset({"APPENDS", "SETITEMS", "ADDITEMS"})
_ADD_FROM_TOP = {"APPEND": 1, "SETITEM": 2, "BUILD": 1}
_NO_STACK = frozenset({"PROTO", "FRAME", "READONLY_BUFFER", "STOP"})
_PUT = frozenset({"PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE"})
_GET = frozenset({"GET", "BINGET", "LONG_BINGET"})


def _refuse(what: str) -> DatasetError:
    return DatasetError(f"{what}; refused before allocating anything (a corrupt or crafted file).")


class _Graph:
    """The containers a pickle builds (nodes) and what each refers to, from its opcodes."""

    def __init__(self) -> None:
        self.kids: list[list[int]] = []
        self.depth: list[int] = []  # a lower bound while building; exact for immutable nodes
        self.stack: list[int] = []
        self.marks: list[int] = []  # stack positions of the MARKs
        self.memo: dict[int, int] = {}

    def node(self, kids: list[int]) -> int:
        depth = 1 + max((self.depth[k] for k in kids if k >= 0), default=0)
        if depth > PICKLE_MAX_DEPTH:
            raise _refuse(f"the pickle nests containers deeper than {PICKLE_MAX_DEPTH} levels")
        self.kids.append(kids)
        self.depth.append(depth)
        return len(self.kids) - 1

    def add(self, container: int, kids: list[int]) -> None:
        if container < 0:  # a scalar or a global holds nothing (the unpickler fails on it)
            return
        self.kids[container].extend(kids)
        depth = 1 + max((self.depth[k] for k in kids if k >= 0), default=0)
        if depth > PICKLE_MAX_DEPTH:
            raise _refuse(f"the pickle nests containers deeper than {PICKLE_MAX_DEPTH} levels")
        self.depth[container] = max(self.depth[container], depth)

    def pop(self, n: int) -> list[int]:
        fence = self.marks[-1] if self.marks else 0
        if len(self.stack) - n < fence:
            raise _refuse("the pickle's stack underflows")
        items = self.stack[len(self.stack) - n :]
        del self.stack[len(self.stack) - n :]
        return items

    def pop_mark(self) -> list[int]:
        if not self.marks:
            raise _refuse("the pickle pops a MARK it never set")
        start = self.marks.pop()
        items = self.stack[start:]
        del self.stack[start:]
        return items

    def top(self) -> int:
        if len(self.stack) <= (self.marks[-1] if self.marks else 0):
            raise _refuse("the pickle's stack underflows")
        return self.stack[-1]


def _step(g: _Graph, name: str, arg: Any) -> None:
    """Simulate one opcode on the graph (only the references; no value is built)."""
    if name in _LEAVES:
        g.stack.append(_LEAF)
    elif name in _EMPTY:
        g.stack.append(g.node([]))
    elif name == "MARK":
        g.marks.append(len(g.stack))
    elif name in _FROM_MARK:
        g.stack.append(g.node(g.pop_mark()))
    elif name in _FROM_TOP:
        g.stack.append(g.node(g.pop(_FROM_TOP[name])))
    elif name in _ADD_FROM_MARK:
        items = g.pop_mark()
        g.add(g.top(), items)
    elif name in _ADD_FROM_TOP:
        items = g.pop(_ADD_FROM_TOP[name])
        g.add(g.top(), items)
    elif name in ("STACK_GLOBAL", "BINPERSID"):
        g.pop(2 if name == "STACK_GLOBAL" else 1)
        g.stack.append(_LEAF)
    elif name == "POP":
        if g.marks and g.marks[-1] == len(g.stack):
            g.marks.pop()
        else:
            g.pop(1)
    elif name == "POP_MARK":
        g.pop_mark()
    elif name == "DUP":
        g.stack.append(g.top())
    elif name in _PUT:
        index = len(g.memo) if name == "MEMOIZE" else int(arg)
        if not 0 <= index <= len(g.memo) + _MEMO_SLACK:
            raise _refuse(f"the pickle stores memo entry {index} after {len(g.memo)} entries")
        g.memo[index] = g.top()
    elif name in _GET:
        if int(arg) not in g.memo:
            raise _refuse(f"the pickle reads memo entry {arg}, never stored")
        g.stack.append(g.memo[int(arg)])
    elif name not in _NO_STACK:
        raise _refuse(f"the pickle uses the opcode {name}")


def _check_graph(g: _Graph, cap: int) -> None:
    """Exact nesting depth, cycles and expanded size over every node, iteratively."""
    n = len(g.kids)
    state = bytearray(n)  # 0 unseen, 1 on the path, 2 done
    depth, size = [0] * n, [0] * n
    for root in range(n):
        if state[root]:
            continue
        state[root] = 1
        path = [[root, 0]]
        while path:
            entry = path[-1]
            kids = g.kids[entry[0]]
            while entry[1] < len(kids) and kids[entry[1]] < 0:
                entry[1] += 1
            if entry[1] < len(kids):
                child = kids[entry[1]]
                entry[1] += 1
                if state[child] == 1:
                    raise _refuse("the pickle holds a reference cycle")
                if state[child] == 0:
                    state[child] = 1
                    path.append([child, 0])
                    if len(path) > PICKLE_MAX_DEPTH:
                        raise _refuse(
                            f"the pickle nests containers deeper than {PICKLE_MAX_DEPTH} levels"
                        )
                continue
            v = path.pop()[0]
            state[v] = 2
            d, s = 1, 1 + len(kids)
            for k in kids:
                if k >= 0:
                    d, s = max(d, depth[k] + 1), s + size[k]
            if d > PICKLE_MAX_DEPTH:
                raise _refuse(f"the pickle nests containers deeper than {PICKLE_MAX_DEPTH} levels")
            if s > cap:
                raise _refuse(f"the pickle's objects expand to more than {cap} references")
            depth[v], size[v] = d, s


def _scan_pickle(data: bytes) -> None:
    """Refuse what the unpickler would turn into a huge allocation or a deep recursion."""
    g = _Graph()
    try:
        for opcode, arg, pos in pickletools.genops(io.BytesIO(data)):
            if opcode.name == "FRAME" and pos + 9 + int(arg) > len(data):
                raise ValueError(f"a frame of {arg} bytes at {pos} runs past the end")
            _step(g, opcode.name, arg)
    except DatasetError:
        raise
    except ValueError as err:  # genops: a declared length past the end, a bad opcode
        raise DatasetError(
            f"not a valid pickle ({err}); refused before allocating anything "
            "(a truncated, corrupt or crafted file)"
        ) from None
    _check_graph(g, cap=10**7 + 16 * len(data))


# --------------------------------------------------------------------------- guarded globals


def _numpy_internal(submodule: str, name: str):
    # numpy >= 2 keeps these in numpy._core, numpy 1.x in numpy.core; try the
    # new location first so that numpy 2 emits no deprecation warning
    for module in (f"numpy._core.{submodule}", f"numpy.core.{submodule}"):
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        if hasattr(mod, name):
            return getattr(mod, name)
    raise pickle.UnpicklingError(f"this numpy has no {submodule}.{name}")


_ALLOWED_KINDS = "biufcSUO"  # bool, integers, floats, complex, bytes / str of fixed width, object
_DTYPE_SPEC = re.compile(r"[<>|=]?[a-zA-Z?]\d{0,6}")


class _DtypeCall:
    """What ``numpy.dtype(spec, align, copy)`` plus BUILD(state) stand for: a plain description.

    The real dtype is made by :func:`_canonical_dtype` when an array or scalar
    uses it, from the spec and the state's byte order and width only: a
    crafted dtype state never reaches numpy.
    """

    def __init__(self, spec: Any, *args: Any) -> None:
        if isinstance(spec, bytes):
            spec = spec.decode("latin1")
        if not isinstance(spec, str) or not _DTYPE_SPEC.fullmatch(spec):
            raise _refuse(f"numpy.dtype({reprlib.repr(spec)}) is not a plain dtype")
        self.spec, self.state = spec, None

    def __setstate__(self, state: Any) -> None:
        self.state = state


def _canonical_dtype(value: Any) -> np.dtype:
    """A fresh numpy dtype for ``value`` (a spec string or a :class:`_DtypeCall`)."""
    call = value if isinstance(value, _DtypeCall) else _DtypeCall(value)
    base = np.dtype(call.spec)
    order, width = "|", -1
    if call.state is not None:
        ok = isinstance(call.state, tuple) and len(call.state) >= 6
        ok = (
            ok and all(x is None for x in call.state[2:5]) and call.state[1] in ("<", ">", "|", "=")
        )
        if not ok or not isinstance(call.state[5], int):
            raise _refuse(f"a dtype state {reprlib.repr(call.state)} is not a plain dtype's")
        order, width = call.state[1], call.state[5]
    if base.kind not in _ALLOWED_KINDS:
        raise _refuse(f"dtype {base} is not a plain numeric, string or object dtype")
    if base.kind in "SU" and base.itemsize == 0 and width > 0:
        base = np.dtype(f"{base.kind}{width // (4 if base.kind == 'U' else 1)}")
    elif width not in (-1, base.itemsize):
        raise _refuse(f"dtype {base} is declared {width} bytes wide")
    return base.newbyteorder(order) if order in "<>" and base.kind not in "SO" else base


class _Budget:
    """The bytes the pickle's calls may still allocate (shared by every call of one load)."""

    def __init__(self, nbytes: int) -> None:
        self.left = nbytes

    def take(self, nbytes: int, what: str) -> None:
        if nbytes > self.left:
            raise _refuse(f"{what} asks for {nbytes} bytes, more than the file can describe")
        self.left -= nbytes


def _shape(value: Any) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        value = (value,)
    if not isinstance(value, tuple) or not all(
        isinstance(d, int) and not isinstance(d, bool) and 0 <= d < 2**62 for d in value
    ):
        raise _refuse(f"the array shape {reprlib.repr(value)} is not a tuple of sizes")
    return value


def _nbytes(shape: tuple[int, ...], dtype: np.dtype) -> int:
    n = dtype.itemsize
    for d in shape:
        n *= d
    return n


class _Array(np.ndarray):
    """An array being unpickled; its ``__setstate__`` checks the state before numpy reads it."""

    _budget: _Budget

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise _refuse(f"an array state {reprlib.repr(state)} is not numpy's")
        shape, dtype, fortran, data = state[-4:]
        shape, dtype = _shape(shape), _canonical_dtype(dtype)
        nbytes = _nbytes(shape, dtype)
        if dtype.kind == "O":
            ok = isinstance(data, list) and len(data) * dtype.itemsize == nbytes
        else:
            if isinstance(data, str):
                data = data.encode("latin1")
            ok = isinstance(data, (bytes, bytearray)) and len(data) == nbytes
        if not ok or not isinstance(fortran, bool):
            raise _refuse(f"an array of shape {list(shape)} x {dtype} comes with other data")
        self._budget.take(nbytes, f"an array of shape {list(shape)} x {dtype}")
        np.ndarray.__setstate__(self, (1, shape, dtype, fortran, data))


class _NdarrayClass:
    """``numpy.ndarray`` as an unpickled argument: only ``_reconstruct`` may use it."""

    def __call__(self, *args: Any, **kwargs: Any) -> None:
        raise _refuse(f"numpy.ndarray{reprlib.repr(args)} is called directly")


_NDARRAY = _NdarrayClass()


def _guards(budget: _Budget) -> dict[str, Callable[..., Any]]:
    """The callables the allowed globals resolve to, sharing ``budget``."""
    reconstruct = _numpy_internal("multiarray", "_reconstruct")
    scalar = _numpy_internal("multiarray", "scalar")
    frombuffer = _numpy_internal("numeric", "_frombuffer")

    def _reconstruct(subtype, shape, dtype):
        if subtype is not _NDARRAY:
            raise _refuse(f"_reconstruct of {type(subtype).__name__}, not numpy.ndarray")
        shape, dtype = _shape(shape), _canonical_dtype(dtype)
        budget.take(_nbytes(shape, dtype), f"an empty array of shape {list(shape)} x {dtype}")
        array = reconstruct(_Array, shape, dtype)
        array._budget = budget
        return array

    def _scalar(dtype, data=None):
        dtype = _canonical_dtype(dtype)
        if dtype.kind == "O":
            return data
        if isinstance(data, str):
            data = data.encode("latin1")
        if not isinstance(data, bytes) or len(data) != dtype.itemsize:
            raise _refuse(f"a {dtype} scalar comes with {type(data).__name__} data")
        return scalar(dtype, data)

    def _frombuffer(buf, dtype, shape, order):
        shape, dtype = _shape(shape), _canonical_dtype(dtype)
        if dtype.kind == "O" or not isinstance(buf, (bytes, bytearray)):
            raise _refuse(f"an array of {dtype} from a {type(buf).__name__} buffer")
        if len(buf) != _nbytes(shape, dtype) or order not in ("C", "F"):
            raise _refuse(f"an array of shape {list(shape)} x {dtype} from {len(buf)} bytes")
        return frombuffer(buf, dtype, shape, order)

    def _sized(kind: type, what: str):
        def make(items=()):
            if not isinstance(items, (list, tuple, set, frozenset, dict)):
                raise _refuse(f"{what}({type(items).__name__}) is not a container copy")
            budget.take(8 * len(items), what)
            return kind(items)

        return make

    def _bytearray(source=b"", encoding=None, errors=None):
        if isinstance(source, str):
            if encoding not in ("latin1", "latin-1"):
                raise _refuse(f"bytearray(str, {encoding!r})")
            source = source.encode("latin1")
        if not isinstance(source, (bytes, bytearray)):
            raise _refuse(f"bytearray({type(source).__name__}) (only a copy of bytes)")
        budget.take(len(source), "bytearray")
        return bytearray(source)

    def _latin1_encode(obj, encoding="latin1"):
        # protocol-2 pickles store bytes as _codecs.encode(str, "latin1")
        if encoding not in ("latin1", "latin-1") or not isinstance(obj, str):
            raise pickle.UnpicklingError(
                f"forbidden call _codecs.encode(..., {encoding!r}): only latin1 byte strings "
                "are allowed"
            )
        budget.take(len(obj), "_codecs.encode")
        return obj.encode("latin1")

    return {
        "_reconstruct": _reconstruct,
        "scalar": _scalar,
        "_frombuffer": _frombuffer,
        "ndarray": _NDARRAY,
        "dtype": _DtypeCall,
        "OrderedDict": _sized(collections.OrderedDict, "OrderedDict"),
        "set": _sized(set, "set"),
        "frozenset": _sized(frozenset, "frozenset"),
        "bytearray": _bytearray,
        "encode": _latin1_encode,
    }


# (module, name) -> the guard it resolves to; nothing outside this table is ever imported
_ALLOWED_GLOBALS: dict[tuple[str, str], str] = {
    **{(f"numpy.{c}.multiarray", "_reconstruct"): "_reconstruct" for c in ("core", "_core")},
    **{(f"numpy.{c}.multiarray", "scalar"): "scalar" for c in ("core", "_core")},
    **{(f"numpy.{c}.numeric", "_frombuffer"): "_frombuffer" for c in ("core", "_core")},
    ("numpy", "ndarray"): "ndarray",
    ("numpy", "dtype"): "dtype",
    ("collections", "OrderedDict"): "OrderedDict",
    ("builtins", "set"): "set",
    ("builtins", "frozenset"): "frozenset",
    ("builtins", "bytearray"): "bytearray",
    ("_codecs", "encode"): "encode",
}


def _plain(obj: Any, seen: dict[int, Any]) -> Any:
    """``obj`` with every unpickled :class:`_Array` turned into a plain ``numpy.ndarray``.

    Recursive, but over at most :data:`PICKLE_MAX_DEPTH` levels (checked by the scan).
    """
    key = id(obj)
    if key in seen:
        return seen[key]
    out = obj
    if isinstance(obj, _Array):
        out = obj.view(np.ndarray)
        if obj.dtype.kind == "O":
            flat = out.reshape(-1)
            for i, item in enumerate(flat):
                flat[i] = _plain(item, seen)
    elif isinstance(obj, list):
        for i, item in enumerate(obj):
            obj[i] = _plain(item, seen)
    elif isinstance(obj, dict):
        for k, item in obj.items():
            obj[k] = _plain(item, seen)
    elif isinstance(obj, tuple):
        items = tuple(_plain(item, seen) for item in obj)
        if any(a is not b for a, b in zip(items, obj, strict=True)):
            out = items
    seen[key] = out
    return out


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that only rebuilds numpy arrays / dtypes / scalars and plain containers.

    Any other global (a class or a function, e.g. ``os.system`` reached via
    ``__reduce__``) is refused with a :class:`pickle.UnpicklingError` naming
    it, before anything is imported or called. Persistent ids are refused too.
    The whole stream is read first and scanned (module docstring): declared
    lengths past the end, nesting deeper than :data:`PICKLE_MAX_DEPTH`,
    cycles, and calls asking for more than ``max_bytes`` (default: twice the
    stream's size + 1 MiB) are refused with a :class:`DatasetError` before
    anything is built.

    >>> import pickle
    >>> RestrictedUnpickler(io.BytesIO(pickle.dumps({"u": np.zeros(2)}))).load()
    {'u': array([0., 0.])}
    """

    def __init__(self, file: BinaryIO, *, max_bytes: int | None = None, **kwargs: Any) -> None:
        data = file.read()
        self._data = bytes(data)
        budget = _Budget(2 * len(self._data) + (1 << 20) if max_bytes is None else max_bytes)
        self._guards = _guards(budget)
        super().__init__(io.BytesIO(self._data), **kwargs)

    def find_class(self, module: str, name: str):
        # protocol < 3 pickles name Python 2 modules (e.g. __builtin__.set);
        # map them as pickle.Unpickler.find_class does, then look them up
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        guard = _ALLOWED_GLOBALS.get((module, name))
        if guard is None:
            raise pickle.UnpicklingError(
                f"forbidden global {module}.{name} in the pickle: only numpy arrays and plain "
                "containers are allowed (refusing to load a file that could execute code)."
            )
        return self._guards[guard]

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("forbidden persistent id in the pickle.")

    def load(self) -> Any:
        _scan_pickle(self._data)
        return _plain(super().load(), {})
