"""Traced programs kept across runs (jadrc.io.programs): loaded, not traced, where everything
they were traced from is the same; traced again where anything differs; never stale."""

import copy
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import export

from jadrc.config.spec import parse_spec
from jadrc.io import programs
from jadrc.io.programs import fingerprint
from jadrc.tune import Problem


@pytest.fixture
def kept(tmp_path):
    """Programs kept in a fresh directory for the test (the suite's own setting restored)."""
    old = programs.enable(tmp_path / "programs")
    yield tmp_path / "programs"
    programs.enable(old)


def _data(effort_weight=1e-3):
    """A small loop (an integrator under a discrete order-1 ADRC, 0.5 s): quick to compile."""
    return {
        "plant": {"type": "lti", "num": [2.0], "den": [1.0, 0.0]},
        "controller": {"order": 1, "b0": 2.0, "wc": 3.0, "wo": 15.0, "dt": 0.01},
        "scenario": {"t_final": 0.5, "reference": {"type": "step", "t0": 0.0}},
        "tune": {"params": ["wc", "wo"], "bounds": {"wc": [1.0, 30.0], "wo": [3.0, 150.0]},
                 "cost": {"tracking": "ise", "effort_weight": effort_weight,
                          "noise_weight": 0.0},
                 "baselines": {"random_search": False, "nelder_mead": False,
                                 "cmaes": False}},
    }


Z = np.log([3.0, 15.0])


def _evaluate(p, z):
    """Value-and-gradient and the batched values of one and of two points (numpy)."""
    z = jnp.asarray(z)
    s = p._scale_arg()
    out = [p._grad(z, s), p._value_batch(z[None], s), p._value_batch(jnp.stack([z, z + 0.1]), s)]
    return [np.asarray(a) for a in jax.tree.leaves(out)]


@dataclasses.dataclass
class _Foreign:  # a class whose code the digest does not cover
    a: float = 1.0


def test_fingerprint_is_by_value_and_refuses_what_it_cannot_encode():
    spec = parse_spec(_data())
    assert fingerprint(spec) == fingerprint(parse_spec(_data()))  # by value, not identity
    assert fingerprint(spec) != fingerprint(parse_spec(_data(effort_weight=2e-3)))
    a = np.arange(6.0)
    b = a.copy()
    b[3] = 3.0 + 1e-15  # one element of an array
    assert fingerprint(a) != fingerprint(b)
    assert fingerprint(a) != fingerprint(a.reshape(2, 3))
    assert fingerprint(a) != fingerprint(a.astype(np.float32))
    weak = jnp.asarray(2.0)
    assert weak.weak_type and fingerprint(weak) != fingerprint(jnp.asarray(weak, weak.dtype))
    assert fingerprint(0.0) != fingerprint(-0.0)
    assert fingerprint(np.float64(1.0)) != fingerprint(1.0)  # strong vs weak in a trace
    extra = dataclasses.replace(spec)
    object.__setattr__(extra, "_set_later", 1.0)  # an attribute beside the fields
    assert fingerprint(extra) != fingerprint(spec)
    assert fingerprint(1) != fingerprint(1.0) != fingerprint(True)
    assert fingerprint({"x": 1, "y": 2}) == fingerprint({"y": 2, "x": 1})
    assert fingerprint((1, 2)) != fingerprint([1, 2])
    assert fingerprint(jax.random.PRNGKey(0)) != fingerprint(jax.random.PRNGKey(1))
    k = 2.0
    for refused in (lambda x: x, lambda x: k * x, _Foreign(), np.array([None]),
                    {1: "not a str key"}, [spec, object()]):
        assert fingerprint(refused) is None, refused
    loop = []
    loop.append(loop)
    assert fingerprint(loop) is None


def test_a_kept_program_is_loaded_not_traced_and_gives_the_same_numbers(kept, monkeypatch):
    z = Z
    plain = _evaluate(Problem(parse_spec(_data())), z)  # the suite's own setting
    first = Problem(parse_spec(_data()))
    got = _evaluate(first, z)
    files = sorted(kept.iterdir())
    # the value-and-gradient and the batched objective for each of its two batch sizes
    assert len(files) == 3 and all(f.suffix == ".jaxexport" for f in files)
    for a, b in zip(got, plain):
        np.testing.assert_array_equal(a, b)

    def no_export(*a, **k):
        raise AssertionError("traced again although the program was kept")

    monkeypatch.setattr(export, "export", no_export)
    again = Problem(parse_spec(_data()))  # another run of the same spec
    for a, b in zip(_evaluate(again, z), plain):
        np.testing.assert_array_equal(a, b)
    assert sorted(kept.iterdir()) == files
    # the L-BFGS step reads the output types from the kept program
    shapes = again._grad.eval_shape(jnp.asarray(z), again.scale_struct())
    assert jax.tree.structure(shapes) == jax.tree.structure(again._grad.fn.eval_shape(
        jnp.asarray(z), again.scale_struct()))


def test_anything_changed_after_parsing_is_traced_again_never_served_stale(kept):
    z = Z
    spec = parse_spec(_data())
    base_p = Problem(spec)
    base = _evaluate(base_p, z)
    n = len(list(kept.iterdir()))
    # the reference of the scenario changed on the parsed spec (its TOML text is the same)
    sc = spec.scenarios[0]
    kw = dict(sc.sim_kwargs, reference=dataclasses.replace(sc.sim_kwargs["reference"],
                                                           amplitude=2.0))
    louder = dataclasses.replace(spec, scenarios=(dataclasses.replace(sc, sim_kwargs=kw),))
    assert louder.text == spec.text
    p = Problem(louder)
    got = _evaluate(p, z)
    assert len(list(kept.iterdir())) == 2 * n  # its own programs
    assert not np.array_equal(got[0], base[0])  # another value
    for a, b in zip(got, [np.asarray(x) for x in jax.tree.leaves(
            [p._grad.fn(jnp.asarray(z), p._scale_arg()),
             p._value_batch.fn(jnp.asarray(z)[None], p._scale_arg()),
             p._value_batch.fn(jnp.stack([jnp.asarray(z), jnp.asarray(z) + 0.1]),
                               p._scale_arg())])]):
        np.testing.assert_array_equal(a, b)  # the values of its own trace
    # float32 instead of float64: other programs again
    with jax.enable_x64(False):
        p32 = Problem(parse_spec(_data()))
        v32 = np.asarray(p32._value_batch(jnp.asarray(z, jnp.float32)[None],
                                          p32._scale_arg())[0])
    assert v32.dtype == np.float32 and len(list(kept.iterdir())) == 2 * n + 1
    v64 = base_p._value_batch(jnp.asarray(z)[None], base_p._scale_arg())[0]
    np.testing.assert_allclose(v32, np.asarray(v64), rtol=1e-4)


def test_a_corrupt_or_foreign_file_is_replaced(kept):
    z = Z
    good = _evaluate(Problem(parse_spec(_data())), z)
    files = sorted(kept.iterdir())
    files[0].write_bytes(b"not a program")
    files[1].write_bytes(files[2].read_bytes())  # a valid program of another call
    for a, b in zip(_evaluate(Problem(parse_spec(_data())), z), good):
        np.testing.assert_array_equal(a, b)
    assert files[0].read_bytes() != b"not a program"
    assert files[1].read_bytes() != files[2].read_bytes()


def test_a_context_it_cannot_encode_is_traced_as_usual(kept):
    p = Problem(parse_spec(_data()))
    f = programs.Program(p._grad.fn, "closure", lambda: (p.spec, lambda: None))
    z, s = jnp.asarray(Z), p._scale_arg()
    np.testing.assert_array_equal(np.asarray(f(z, s)[0][0]), np.asarray(p._grad.fn(z, s)[0][0]))
    assert not any(kept.glob("closure-*"))
    assert f._cache_size() == 1  # the jit's own program
    g = copy.copy(f)  # a copy is the same program (its attribute lookups do not recurse)
    assert g.fn is f.fn and g.name == "closure"


def test_the_command_line_keeps_programs_beside_its_compilation_cache(tmp_path, monkeypatch):
    from jadrc.cli.main import compilation_cache

    old = programs.directory()
    old_dir = jax.config.jax_compilation_cache_dir
    old_min = jax.config.jax_persistent_cache_min_compile_time_secs
    monkeypatch.setenv("JADRC_CACHE_DIR", str(tmp_path / "c"))
    monkeypatch.delenv("JADRC_CACHE_MIN_COMPILE_S", raising=False)
    try:
        assert compilation_cache() == tmp_path / "c"
        assert programs.directory() == tmp_path / "c" / "programs"
        # every compiled program is kept by default (a warm run compiled ~50 small ones)
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
        monkeypatch.setenv("JADRC_CACHE_MIN_COMPILE_S", "0.5")
        compilation_cache()
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.5
        programs.enable(None)
        monkeypatch.setenv("JADRC_NO_CACHE", "1")
        assert compilation_cache() is None and programs.directory() is None
    finally:
        programs.enable(old)
        jax.config.update("jax_compilation_cache_dir", old_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", old_min)


def test_enable_cache_from_python_keeps_a_problems_programs_for_the_next_run(tmp_path):
    from jadrc.io import enable_cache

    old = programs.directory()
    old_dir = jax.config.jax_compilation_cache_dir
    old_min = jax.config.jax_persistent_cache_min_compile_time_secs
    try:
        with pytest.raises(ValueError, match="min_compile_s must be a number of seconds >= 0"):
            enable_cache(tmp_path / "c", min_compile_s=-1.0)
        assert programs.directory() == old  # refused before anything changed
        assert enable_cache(tmp_path / "c", min_compile_s=0.25) == tmp_path / "c"
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.25
        assert programs.directory() == tmp_path / "c" / "programs"
        first = _evaluate(Problem(parse_spec(_data())), Z)
        stored = sorted(q.name for q in (tmp_path / "c" / "programs").iterdir())
        assert any(n.startswith("value_and_grad") for n in stored), stored
        again = _evaluate(Problem(parse_spec(_data())), Z)  # a new Problem loads them
        assert sorted(q.name for q in (tmp_path / "c" / "programs").iterdir()) == stored
        for a, b in zip(first, again):
            np.testing.assert_array_equal(a, b)
        (tmp_path / "ro").write_text("a file, not a directory")
        assert enable_cache(tmp_path / "ro" / "sub") is None  # cannot be created: off
    finally:
        programs.enable(old)
        jax.config.update("jax_compilation_cache_dir", old_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", old_min)


def test_a_sweep_sharded_over_devices_loads_its_programs_per_device_count(kept, monkeypatch):
    from test_sweep import EQ37, SWEEP, spec_of

    from jadrc import sweep as sw

    assert jax.local_device_count() >= 2
    spec = spec_of(EQ37.replace("t_final = 2.0", "t_final = 0.3")
                   + SWEEP.replace("trajectories = 2", "trajectories = 0"))
    programs.enable(None)
    plain = {d: sw.run_sweep(spec, devices=d, chunk=12) for d in (1, 2)}
    programs.enable(kept)
    first = {d: sw.run_sweep(spec, devices=d, chunk=12) for d in (1, 2)}
    files = sorted(kept.iterdir())
    assert len(files) == 2 and all(f.name.startswith("sweep_chunk_fast-") for f in files)

    def no_export(*a, **k):
        raise AssertionError("traced again although the program was kept")

    monkeypatch.setattr(export, "export", no_export)
    again = {d: sw.run_sweep(spec, devices=d, chunk=12) for d in (1, 2)}
    assert sorted(kept.iterdir()) == files
    for d in (1, 2):
        assert again[d].devices == d
        for r in (first[d], again[d]):
            for name, v in plain[d].metrics.items():
                np.testing.assert_array_equal(r.metrics[name], v, err_msg=name)
            np.testing.assert_array_equal(r.diverged, plain[d].diverged)
            np.testing.assert_array_equal(r.settled, plain[d].settled)


def test_the_context_is_read_at_the_first_call(kept, monkeypatch):
    state = {"scale": np.asarray(2.0)}
    f = jax.jit(lambda x: x * state["scale"])
    a = programs.Program(f, "scaled", lambda: state["scale"])
    state["scale"] = np.asarray(3.0)  # changed before the first call (the trace sees 3)
    np.testing.assert_array_equal(np.asarray(a(jnp.ones(2))), [3.0, 3.0])
    monkeypatch.setattr(export, "export", lambda *a, **k: (_ for _ in ()).throw(
        AssertionError("traced again")))
    b = programs.Program(jax.jit(lambda x: x * state["scale"]), "scaled", lambda: state["scale"])
    np.testing.assert_array_equal(np.asarray(b(jnp.ones(2))), [3.0, 3.0])  # loaded: same key
    assert len(list(kept.iterdir())) == 1


def test_compilation_cache_entries_appear_whole(tmp_path, monkeypatch):
    """A cache entry is written to a temporary file and renamed onto its name: a reader that
    finds it reads all of it (JAX's own write_bytes let a concurrent reader see a truncated
    executable, which crashed a test worker)."""
    import os

    from jax._src.lru_cache import LRUCache

    from jadrc.io.xla_cache import atomic_writes

    assert atomic_writes() and atomic_writes()  # idempotent
    cache = LRUCache(str(tmp_path), max_size=-1)
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        # at the moment of the rename the entry does not exist yet and the temporary file is
        # complete
        seen.append((os.path.exists(dst), os.path.getsize(src)))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    value = bytes(range(256)) * 4096
    cache.put("k1", value)
    assert seen == [(False, len(value))]
    assert cache.get("k1") == value
    cache.put("k1", b"other")  # an existing entry is kept, as JAX does
    assert cache.get("k1") == value and len(seen) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k1-cache"]  # no temporary left


def test_compiles_and_cache_loads_take_turns_across_threads():
    """While one thread holds the compile lock, a second thread's compilation waits for it;
    running a compiled program does not."""
    import threading

    from jax._src import compiler

    from jadrc.io.xla_cache import COMPILE_LOCK, serialize_compiles

    assert serialize_compiles() and serialize_compiles()  # idempotent: wrapped once
    assert getattr(compiler.compile_or_get_cached, "__wrapped__", None) is not None
    assert not hasattr(compiler.compile_or_get_cached.__wrapped__, "__wrapped__")
    ready = jax.jit(lambda x: x * 3.0)
    ready(jnp.ones(3)).block_until_ready()
    done = threading.Event()

    def compile_new():
        jax.jit(lambda x: jnp.sin(x) * 7.25 + 0.125)(jnp.ones(5)).block_until_ready()
        done.set()

    with COMPILE_LOCK:
        t = threading.Thread(target=compile_new)
        t.start()
        assert not done.wait(1.0)  # blocked on the lock, whatever the machine's speed
        assert float(ready(jnp.ones(3))[0]) == 3.0  # a compiled program runs meanwhile
    t.join(60)
    assert done.is_set()

