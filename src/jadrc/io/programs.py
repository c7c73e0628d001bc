"""Traced programs kept across runs: a command run again skips tracing and lowering.

JAX's persistent compilation cache keeps compiled code, but every run still traces its jitted
functions to jaxprs and lowers them to StableHLO before it can look that code up (about 4 s of
the default ``jadrc autotune``).  A :class:`Program` wraps a jitted function of arrays; where
the cache is on (:func:`enable`: the command line turns it on beside JAX's), its first call
for each argument signature loads the function's exported StableHLO (``jax.export``) from a
file named by a digest of everything the trace depends on, or exports and stores it there;
the call then runs the exported program (JAX's cache holds its compiled code).

What the digest covers, and why a stale program cannot be served:

* the *context*: the objects the function closes over, by value (:func:`fingerprint`: every
  array's bytes, dtype, shape and weak type; every dataclass field, container item and
  scalar).  An object it cannot encode exactly (a lambda, a closure, an instance of a class
  defined outside jadrc and its libraries, an object array) turns the cache off for that
  program: it is traced as usual;
* the source of the installed jadrc package (every ``.py`` and ``.toml`` file), the versions of
  Python, jax, jaxlib, equinox, optax, diffrax and numpy, the backend and its devices;
* JAX's whole configuration at the call (``jax_enable_x64`` among it), the program's name and
  its arguments' shapes, dtypes, weak types and shardings (a program sharded over devices
  is kept per device count; one of several processes is traced as usual).

A function whose outputs are not plain containers (dicts, tuples, lists of arrays: a module
such as a ``SimResult`` is not serializable) or that holds a host callback cannot be exported:
it is traced as usual. A file that cannot be read or does not match the call (other argument
types, platform or device count) is exported again and replaced. Files are written atomically
(temporary file and rename), so concurrent runs share the directory; nothing is evicted (delete
the directory to reclaim space; each program is 20-60 KB). Without :func:`enable` (the Python
API's default), a :class:`Program` is its jitted function.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import importlib.metadata
import sys
import threading
import types
from pathlib import Path, PurePath

import jax
import numpy as np

from .files import atomic_write_bytes

__all__ = ["Program", "enable", "directory", "fingerprint"]

_STATE = {"dir": None}

#: the libraries whose code a traced program may contain (their versions are in the digest)
_LIBRARIES = ("jax", "jaxlib", "equinox", "optax", "diffrax", "numpy")
#: the modules whose classes and functions are encoded by name (their code is in the digest)
_KNOWN = ("jadrc",) + _LIBRARIES + ("builtins", "ml_dtypes", "lineax", "optimistix")


def enable(path) -> Path | None:
    """Keep programs under ``path`` from now on (``None``: stop); returns the previous path."""
    old = _STATE["dir"]
    _STATE["dir"] = None if path is None else Path(path)
    return old


def directory() -> Path | None:
    """Where programs are kept now (``None``: the cache is off)."""
    return _STATE["dir"]


class _Refused(Exception):
    """An object :func:`fingerprint` cannot encode exactly."""


def fingerprint(obj) -> str | None:
    """A SHA-256 digest of ``obj`` by value, or ``None`` where a part of it cannot be encoded
    exactly (see the module)."""
    h = hashlib.sha256()
    try:
        _feed(h, obj, set())
    except _Refused:
        return None
    return h.hexdigest()


def _known(mod: str | None) -> bool:
    top = (mod or "").split(".")[0]
    return top in _KNOWN


def _name(obj) -> str:
    mod, qual = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    if not _known(mod) or not qual or "<" in qual:  # a lambda or a local (closure) definition
        raise _Refused(obj)
    return f"{mod}:{qual}"


def _feed(h, obj, seen: set) -> None:
    u = h.update
    if isinstance(obj, (np.ndarray, np.generic)):  # before float: np.float64 is a float
        a = np.asarray(obj)
        if a.dtype.hasobject:
            raise _Refused(obj)
        u(f"np:{type(obj).__name__}:{a.dtype.str}:{a.shape};".encode())
        u(np.ascontiguousarray(a).tobytes())
    elif obj is None or isinstance(obj, (bool, int, str, bytes)):
        u(f"{type(obj).__name__}:{obj!r};".encode())
    elif isinstance(obj, float):
        u(f"float:{obj.hex()};".encode())
    elif isinstance(obj, complex):
        u(f"complex:{obj.real.hex()},{obj.imag.hex()};".encode())
    elif isinstance(obj, enum.Enum):
        u(f"enum:{_name(type(obj))}:{obj.name};".encode())
    elif isinstance(obj, PurePath):
        u(f"path:{obj!s};".encode())
    elif isinstance(obj, np.dtype):
        u(f"dtype:{obj.str};".encode())
    elif isinstance(obj, jax.Array):
        impl = ""
        if jax.dtypes.issubdtype(obj.dtype, jax.dtypes.prng_key):
            impl = str(jax.random.key_impl(obj))
            obj = jax.random.key_data(obj)
        a = np.asarray(obj)
        u(f"jax:{impl}:{a.dtype.str}:{a.shape}:{obj.weak_type};".encode())
        u(np.ascontiguousarray(a).tobytes())
    elif isinstance(obj, (types.FunctionType, types.BuiltinFunctionType, type)):
        if getattr(obj, "__closure__", None):
            raise _Refused(obj)
        u(f"code:{_name(obj)};".encode())
    else:
        if id(obj) in seen:  # a cycle
            raise _Refused(obj)
        seen = seen | {id(obj)}
        if dataclasses.is_dataclass(obj):
            u(f"dc:{_name(type(obj))}{{".encode())
            names = [f.name for f in dataclasses.fields(obj)]
            # and any attribute set beside the fields (dunder names are the class's own)
            names += sorted(k for k in getattr(obj, "__dict__", {})
                            if k not in names and not k.startswith("__"))
            for n in names:
                u(f"{n}=".encode())
                _feed(h, getattr(obj, n), seen)
            u(b"}")
        elif isinstance(obj, (tuple, list)):
            kind = _name(type(obj)) if type(obj) not in (tuple, list) else type(obj).__name__
            u(f"seq:{kind}:{len(obj)}[".encode())
            for v in obj:
                _feed(h, v, seen)
            u(b"]")
        elif isinstance(obj, dict):
            if type(obj) is not dict or not all(isinstance(k, str) for k in obj):
                raise _Refused(obj)
            u(f"dict:{len(obj)}{{".encode())
            for k in sorted(obj):
                _feed(h, k, seen)
                _feed(h, obj[k], seen)
            u(b"}")
        elif isinstance(obj, types.SimpleNamespace):
            _feed(h, dict(vars(obj)), seen)
        elif isinstance(obj, functools.partial):
            u(b"partial(")
            _feed(h, (obj.func, obj.args, dict(obj.keywords)), seen)
            u(b")")
        else:
            raise _Refused(obj)


@functools.cache
def environment() -> str:
    """The digest of what every program depends on besides its context (see the module)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[1]  # the jadrc package
    for p in sorted(root.rglob("*")):
        if p.suffix in (".py", ".toml") and p.is_file():
            h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    versions = []
    for lib in _LIBRARIES:
        try:
            versions.append(f"{lib}={importlib.metadata.version(lib)}")
        except importlib.metadata.PackageNotFoundError:
            versions.append(f"{lib}=?")
    h.update(";".join(versions).encode())
    h.update(sys.version.encode())
    devs = jax.devices()
    h.update(f"{jax.default_backend()}:{len(devs)}:{devs[0].device_kind}".encode())
    return h.hexdigest()


def _config() -> str:
    return hashlib.sha256(repr(sorted((k, repr(v)) for k, v in jax.config.values.items()))
                          .encode()).hexdigest()


def _sharding(a):
    """A sharding over several devices of ``a`` (an array or a ShapeDtypeStruct), or None."""
    from jax.sharding import NamedSharding

    try:
        s = a.sharding
    except Exception:  # a tracer, a numpy array
        s = None
    return s if isinstance(s, NamedSharding) and s.num_devices > 1 else None


def _struct(a):
    t = a if isinstance(a, jax.ShapeDtypeStruct) else jax.typeof(a)
    s = _sharding(a)
    return jax.ShapeDtypeStruct(t.shape, t.dtype, weak_type=bool(getattr(t, "weak_type", False)),
                                **({} if s is None else {"sharding": s}))


def _signature(a):
    t = _struct(a)
    s = _sharding(t)
    return (t.shape, str(t.dtype), t.weak_type,
            None if s is None else (tuple(s.mesh.shape.items()), str(s.spec)))


class Program:
    """``fn`` (a jitted function of arrays) kept across runs where the cache is on (see the
    module); otherwise ``fn`` itself.  ``context()`` returns every object ``fn`` closes over;
    it is read at the first call, when ``fn`` is traced too (a jit's trace also sees the
    values of its first call).  ``name`` tells the programs of one context apart.  The jitted
    function's own methods (``trace``, ``_cache_size``, ...) pass through to ``fn``."""

    def __init__(self, fn, name: str, context):
        self.fn, self.name, self.context = fn, name, context
        self._digest = False  # not computed yet
        self._calls = {}  # (dir, config, argument types) -> (exported, jitted call)
        # threads that call first with the same types (autotune's baselines beside its
        # gradient run) load or export once
        self._lock = threading.Lock()

    def __getattr__(self, attr):  # only for attributes the Program lacks
        if attr.startswith("__") or attr in ("fn", "name", "context", "_digest", "_calls",
                                                 "_lock"):
            raise AttributeError(attr)  # (copy and pickle look these up before __init__)
        return getattr(self.fn, attr)

    def _exported(self, args):
        d = _STATE["dir"]
        if d is None:
            return None
        if self._digest is None or jax.process_count() > 1:
            return None  # a context that cannot be kept; arrays of several processes
        avals = tuple(map(_signature, jax.tree.leaves(args)))
        k = (str(d), _config(), str(jax.tree.structure(args)), avals)
        if k in self._calls:
            return self._calls[k]
        with self._lock:
            if self._digest is False:
                ctx = fingerprint(self.context())
                self._digest = None if ctx is None else hashlib.sha256(
                    f"{environment()}:{type(self).__qualname__}:{self.name}:{ctx}".encode()
                ).hexdigest()
            if self._digest is None:
                return None
            if k not in self._calls:
                self._calls[k] = self._load_or_export(
                    d, hashlib.sha256(repr(k).encode()).hexdigest(), args)
            return self._calls[k]

    def _load_or_export(self, d: Path, key: str, args):
        from jax import export

        path = d / f"{self.name}-{self._digest[:16]}-{key[:32]}.jaxexport"
        want = [_struct(a) for a in jax.tree.leaves(args)]
        n_dev = max([1] + [s.num_devices for s in map(_sharding, want) if s is not None])
        try:
            exp = export.deserialize(bytearray(path.read_bytes()))
            if ([(a.shape, a.dtype) for a in exp.in_avals] != [(a.shape, a.dtype) for a in want]
                    or exp.nr_devices != n_dev or jax.default_backend() not in exp.platforms):
                raise ValueError("a program for another call")
        except Exception:  # absent, unreadable, another call, flatbuffers missing
            try:  # traced from the argument types alone (a call from inside a trace works)
                exp = export.export(self.fn)(*jax.tree.map(_struct, args))
                data = exp.serialize()
            except Exception:  # not exportable: traced as usual
                return None
            try:
                atomic_write_bytes(path, bytes(data))
            except OSError:
                pass  # only slower next time
        return exp, jax.jit(exp.call)

    def _cache_size(self) -> int:
        """Compiled programs behind this one: the kept ones called and the jit's own."""
        return sum(v is not None for v in self._calls.values()) + self.fn._cache_size()

    def __call__(self, *args):
        got = self._exported(args)
        return self.fn(*args) if got is None else got[1](*args)

    def lower(self, *args):
        """Ahead-of-time lowering (arrays or ShapeDtypeStructs), of the kept program where
        there is one."""
        got = self._exported(args)
        return (self.fn if got is None else got[1]).lower(*args)

    def eval_shape(self, *args):
        """The output's shapes and dtypes (from the kept program where there is one)."""
        got = self._exported(args)
        if got is None:
            return self.fn.eval_shape(*args)
        exp = got[0]
        return jax.tree.unflatten(exp.out_tree, [jax.ShapeDtypeStruct(a.shape, a.dtype)
                                                 for a in exp.out_avals])

