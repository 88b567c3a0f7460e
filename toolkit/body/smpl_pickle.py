"""Official SMPL / SMPL-H / SMPL-X / MANO `.pkl` model files (Python-2 chumpy pickles), read
without chumpy and without running anything the file asks for.

A pickle is a program: its opcodes call whatever globals it names. This reader first scans the whole
opcode stream (`pickletools`' opcode table): a truncated file, globals other than those below, and
the opcodes model files never use (persistent ids, extension codes, old-style INST/OBJ instances,
out-of-band buffers) are refused before a single opcode runs. It then unpickles with `pickle._Unpickler` (the pure-Python unpickler, whose opcodes
can be checked one by one) that resolves only the globals model files use, each mapped to a checked
stand-in: numpy array, dtype and scalar reconstruction, scipy.sparse csc/csr/coo matrices, chumpy
classes (kept as their stored arrays), `set`, `object`, `copyreg._reconstructor` and `_codecs.encode`
of Python-2 strings. Calls, object creation, state setting and container updates are checked against
these stand-ins, so even an allowed global cannot be turned into another use.
"""

from __future__ import annotations

import io
import pickle
import pickletools
from collections import deque
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from toolkit.errors import UnderclothError

_SPARSE_FORMATS = {"csc_matrix": sp.csc_matrix, "csr_matrix": sp.csr_matrix, "coo_matrix": sp.coo_matrix}
_REFUSED_OPCODES = {"PERSID", "BINPERSID", "EXT1", "EXT2", "EXT4", "INST", "OBJ", "NEXT_BUFFER",
                    "READONLY_BUFFER"}
_STRING_OPCODES = {"UNICODE", "SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "BINSTRING", "SHORT_BINSTRING"}
_CHUMPY_MODULES = {"chumpy", "chumpy.ch", "chumpy.ch_ops", "chumpy.reordering", "chumpy.linalg",
                   "chumpy.logic", "chumpy.utils"}


class RefusedPickle(Exception):
    """The pickle asks for something model files never contain; the message says what."""


class ChumpyArray:
    """Stand-in for chumpy's classes while unpickling: keeps the pickled state; `value` is the array."""

    def __setstate__(self, state):
        self.state = state if isinstance(state, dict) else {"x": state}

    @property
    def value(self) -> np.ndarray:
        if "x" not in self.state:
            raise ValueError("a chumpy expression without a stored value ('x'); save the model's arrays first")
        x = self.state["x"]
        return x.value if isinstance(x, ChumpyArray) else np.asarray(x)


class SparseState:
    """Stand-in for a pickled scipy sparse matrix of any scipy version; `value` rebuilds it."""

    fmt = "csc_matrix"

    def __setstate__(self, state):
        if not isinstance(state, dict):
            raise RefusedPickle(f"a {self.fmt} with a {type(state).__name__} state")
        self.state = state

    @property
    def value(self) -> sp.spmatrix:
        s = self.state
        shape = tuple(int(n) for n in s.get("_shape", s.get("shape")))
        if self.fmt == "coo_matrix":
            row, col = s["coords"] if "coords" in s else (s["row"], s["col"])
            return sp.coo_matrix((s["data"], (row, col)), shape=shape)
        return _SPARSE_FORMATS[self.fmt]((s["data"], s["indices"], s["indptr"]), shape=shape)


_SPARSE_STANDINS = {name: type(name, (SparseState,), {"fmt": name}) for name in _SPARSE_FORMATS}
_STANDIN_CLASSES = (ChumpyArray, *_SPARSE_STANDINS.values())


def _reconstruct(cls, shape, dtype):
    """numpy's `multiarray._reconstruct`: an empty ndarray whose state follows (BUILD)."""
    if cls is not np.ndarray:
        raise RefusedPickle(f"array reconstruction of {cls!r}")
    return np.ndarray(shape, np.dtype(dtype))


def _dtype(spec, align=False, copy=True):
    """numpy.dtype as pickled: a fresh dtype (copy=True) whose state follows, so shared ones stay intact."""
    if not isinstance(spec, (str, bytes)):
        raise RefusedPickle(f"numpy.dtype of a {type(spec).__name__}")
    return np.dtype(spec, bool(align), True)


def _scalar(dtype, data=None):
    """numpy's `multiarray.scalar`: one value of `dtype` from its raw bytes (the object itself for 'O')."""
    if not isinstance(dtype, np.dtype):
        raise RefusedPickle(f"numpy scalar of a {type(dtype).__name__}")
    if dtype.hasobject:
        return data
    raw = data.encode("latin1") if isinstance(data, str) else bytes(data)
    return np.frombuffer(raw, dtype=dtype, count=1)[0]


def _frombuffer(buffer, dtype, shape, order):
    """numpy's `numeric._frombuffer` (protocol-5 arrays)."""
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise RefusedPickle("numpy frombuffer without a plain dtype")
    return np.frombuffer(buffer, dtype=dtype).reshape(shape, order="F" if order == "F" else "C")


def _encode(text, encoding):
    """`_codecs.encode` as Python 3 pickles bytes for protocols 0-2: latin-1 only."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise RefusedPickle(f"_codecs.encode with encoding {encoding!r}")
    return text.encode("latin1")


def _reconstructor(cls, base, state):
    """copyreg._reconstructor for protocol-0/1 objects: only the stand-ins, on `object`."""
    if cls not in _STANDIN_CLASSES or base is not object or state is not None:
        raise RefusedPickle(f"copyreg._reconstructor of {cls!r}")
    return object.__new__(cls)


def _set_of(kind):
    def build(items=()):
        if not isinstance(items, (list, tuple)):
            raise RefusedPickle(f"{kind.__name__} of a {type(items).__name__}")
        return kind(items)
    return build


_GLOBALS = {
    **{(f"numpy.{core}.{module}", name): f for core in ("core", "_core") for module, name, f in (
        ("multiarray", "_reconstruct", _reconstruct), ("multiarray", "scalar", _scalar),
        ("numeric", "_frombuffer", _frombuffer))},
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): _dtype,
    ("_codecs", "encode"): _encode,
    ("copy_reg", "_reconstructor"): _reconstructor, ("copyreg", "_reconstructor"): _reconstructor,
    ("__builtin__", "object"): object, ("builtins", "object"): object,
    ("__builtin__", "set"): _set_of(set), ("builtins", "set"): _set_of(set),
    ("__builtin__", "frozenset"): _set_of(frozenset), ("builtins", "frozenset"): _set_of(frozenset),
    **{(module, name): cls for name, cls in _SPARSE_STANDINS.items()
       for module in ("scipy.sparse", f"scipy.sparse.{name[:3]}", f"scipy.sparse._{name[:3]}")},
}
_CALLABLE = {id(f) for f in _GLOBALS.values() if f not in (np.ndarray, object) and f not in _STANDIN_CLASSES}
_BUILDABLE = (np.ndarray, np.dtype, *_STANDIN_CLASSES)


def _checked(opcode: str, target, allowed):
    """A dispatch entry that runs `opcode` only when `target(unpickler)` passes `allowed`."""
    run = pickle._Unpickler.dispatch[getattr(pickle, opcode)[0]]

    def load(self):
        try:
            obj = target(self)
        except IndexError:  # a malformed stack: the opcode itself reports it
            obj = None
        else:
            if not allowed(obj):
                raise RefusedPickle(f"opcode {opcode} on {type(obj).__name__} {_describe(obj)}")
        run(self)
    return load


def _describe(obj) -> str:
    return getattr(obj, "__qualname__", "") or repr(obj)[:60]


def _under_mark(self):
    return self.metastack[-1][-1]


class _ModelUnpickler(pickle._Unpickler):
    """The pure-Python unpickler restricted to what model files contain (see the module docstring)."""

    dispatch = dict(pickle._Unpickler.dispatch)
    dispatch.update({
        pickle.REDUCE[0]: _checked("REDUCE", lambda u: u.stack[-2], lambda f: id(f) in _CALLABLE),
        pickle.NEWOBJ[0]: _checked("NEWOBJ", lambda u: u.stack[-2], lambda c: c in _STANDIN_CLASSES),
        pickle.NEWOBJ_EX[0]: _checked("NEWOBJ_EX", lambda u: u.stack[-3], lambda c: c in _STANDIN_CLASSES),
        pickle.BUILD[0]: _checked("BUILD", lambda u: u.stack[-2], lambda o: isinstance(o, _BUILDABLE)),
        pickle.APPEND[0]: _checked("APPEND", lambda u: u.stack[-2], lambda o: type(o) is list),
        pickle.APPENDS[0]: _checked("APPENDS", _under_mark, lambda o: type(o) is list),
        pickle.SETITEM[0]: _checked("SETITEM", lambda u: u.stack[-3], lambda o: type(o) is dict),
        pickle.SETITEMS[0]: _checked("SETITEMS", _under_mark, lambda o: type(o) is dict),
        pickle.ADDITEMS[0]: _checked("ADDITEMS", _under_mark, lambda o: type(o) is set),
    })

    def find_class(self, module: str, name: str):
        return _resolve(module, name)


def _resolve(module: str, name: str):
    """The stand-in for an allowed global; any other global is refused."""
    if module in _CHUMPY_MODULES and name.isidentifier():
        return ChumpyArray
    if (module, name) in _GLOBALS:
        return _GLOBALS[(module, name)]
    raise RefusedPickle(f"global {module}.{name}")


def _scan(blob: bytes) -> None:
    """Walk the opcodes without running them: refuse unknown globals (GLOBAL, INST, and STACK_GLOBAL
    of plain strings), the opcodes model files never use, and (ValueError) an incomplete stream."""
    memo, pushed = {}, deque([None, None], maxlen=2)  # the last two values pushed, str or None
    for op, arg, pos in _opcodes(blob):
        if op.name in ("GLOBAL", "INST"):
            _resolve(*arg.split(" ", 1))
        elif op.name == "STACK_GLOBAL" and all(isinstance(v, str) for v in pushed):
            _resolve(*pushed)
        if op.name in _REFUSED_OPCODES:
            raise RefusedPickle(f"opcode {op.name} at byte {pos}")
        if op.name in ("MEMOIZE", "PUT", "BINPUT", "LONG_BINPUT"):
            memo[len(memo) if arg is None else arg] = pushed[-1]
        elif op.name in ("GET", "BINGET", "LONG_BINGET"):
            pushed.append(memo.get(arg))
        elif op.name != "FRAME":
            pushed.append(arg if op.name in _STRING_OPCODES else None)


def _opcodes(blob: bytes):
    """(opcode, argument, position) up to STOP, like `pickletools.genops`, except that Python-2
    STRING arguments (which hold raw array bytes in protocol 0) stay undecoded bytes."""
    f = io.BytesIO(blob)
    while True:
        pos, code = f.tell(), f.read(1)
        op = pickletools.code2op.get(code.decode("latin-1"))
        if op is None:
            raise ValueError(f"{'end of data' if not code else f'unknown opcode {code!r}'} at byte {pos}")
        if op.arg is None:
            arg = None
        elif op.arg is pickletools.stringnl:
            arg = pickletools.read_stringnl(f, decode=False)
        else:
            arg = op.arg.reader(f)
        yield op, arg, pos
        if op.name == "STOP":
            return


def _plain(obj):
    """Replace the unpickling stand-ins by numpy arrays / scipy matrices."""
    if isinstance(obj, (ChumpyArray, SparseState)):
        return obj.value
    return obj


def read_smpl_pickle(path: Path, keys: tuple[str, ...]) -> dict:
    """The entries `keys` of an SMPL-style model pickle, as arrays / scipy matrices / strings."""
    blob = Path(path).read_bytes()
    try:
        try:
            _scan(blob)
        except ValueError as exc:  # pickletools: the opcode stream ends early or is malformed
            raise UnderclothError(f"{path}: truncated or damaged pickle ({exc}); nothing in it was run") from None
        data = _ModelUnpickler(io.BytesIO(blob), encoding="latin1").load()
    except RefusedPickle as exc:
        raise UnderclothError(
            f"{path}: refused: the pickle asks for {exc}, which SMPL/SMPL-X/MANO model files do not "
            "contain; nothing in it was run. Use the model's official file, or convert it to .npz "
            "where it was made") from None
    if not isinstance(data, dict):
        raise UnderclothError(f"{path}: not an SMPL model pickle (holds a {type(data).__name__}, not a dict)")
    return {str(k): _plain(v) for k, v in data.items() if str(k) in keys}
