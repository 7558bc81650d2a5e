"""Property tests over the Python arguments of the public API (hypothesis).

Whatever a caller passes, a call either succeeds or raises a subclass of ``cwyc.CwycError``
whose message names the argument: no builtin exception escapes, nothing is silently coerced
(the oracles below say exactly which values succeed), no process aborts. Budgets are small:
every test runs in well under a second or two.
"""

import math
import os
import uuid

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import cwyc

# CWYC_HYPOTHESIS_EXAMPLES=1000 for a longer search; no example database is written.
EXAMPLES = int(os.environ.get("CWYC_HYPOTHESIS_EXAMPLES", "40"))
FAST = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])
U64 = 2**64 - 1

# Values of every kind a caller might pass by mistake.
junk = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.binary(max_size=4),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.sampled_from([np.int64(3), np.uint8(200), np.float32(1.0), np.bool_(True), 1 + 2j, object()]),
)


def is_int(v):
    """An integer argument as the API reads it: an int or NumPy integer, not a bool."""
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def call(f, *args, **kwargs):
    """``(result, None)`` or ``(None, error)`` for a cwyc error; anything else propagates."""
    try:
        return f(*args, **kwargs), None
    except cwyc.CwycError as e:
        assert str(e), "an error without a message"
        return None, e


def expect(ok, f, *args, name=None, error=cwyc.CwycError, **kwargs):
    result, err = call(f, *args, **kwargs)
    if ok:
        assert err is None, f"rejected a valid argument: {err!r}"
    else:
        assert err is not None, f"accepted an invalid argument (result {result!r})"
        assert isinstance(err, error), repr(err)
        if name is not None:
            assert name in str(err), (name, str(err))
    return result


# -- the arena -----------------------------------------------------------------------------
@FAST
@given(seed=junk | st.integers(0, U64) | st.integers(U64 - 2, U64 + 2))
def test_arena_reset_accepts_exactly_the_u64_seeds(seed):
    arena = cwyc.Arena()
    ok = is_int(seed) and 0 <= int(seed) <= U64
    obs = expect(ok, arena.reset, seed, name="seed", error=cwyc.ConfigError)
    if ok:
        assert obs.shape == (16,) and np.isfinite(obs).all()


@FAST
@given(size=junk | st.integers(-5, 40) | st.integers(4097, 4100) | st.integers(2**31, 2**70))
def test_arena_render_size_is_bounded(size):
    arena = cwyc.Arena()
    arena.reset(0)
    ok = size is None or (is_int(size) and 16 <= int(size) <= 4096)  # None: the default 320
    if ok and size is not None and int(size) > 64:
        return  # valid, but slow to draw many of
    frame = expect(ok, arena.render, size, name="size", error=cwyc.ConfigError)
    if ok:
        assert frame.shape[2] == 3 and frame.shape[0] == (320 if size is None else int(size))


_dtypes = st.sampled_from(
    [np.float32, np.float64, np.float16, np.int8, np.int64, np.uint16, np.bool_, np.complex64, np.str_, np.object_]
)
actions = st.one_of(
    hnp.arrays(_dtypes, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=3)),
    hnp.arrays(st.sampled_from([np.float32, np.float64]), (2,),
               elements=st.floats(allow_nan=True, allow_infinity=True, width=32)),
    st.lists(st.floats(allow_nan=True), min_size=0, max_size=3),
    junk,
)


def _valid_action(action, shape):
    try:
        a = np.asarray(action)
    except Exception:
        return False
    if a.shape != shape or a.dtype.kind not in "iuf":
        return False
    return bool(np.isfinite(a.astype(np.float64)).all())


@FAST
@given(action=actions)
def test_arena_step_accepts_exactly_finite_real_pairs(action):
    arena = cwyc.Arena()
    arena.reset(1)
    before = arena.observation().copy()
    obs = expect(_valid_action(action, (2,)), arena.step, action, error=cwyc.ActionError)
    if obs is None:
        np.testing.assert_array_equal(arena.observation(), before)  # nothing moved
    else:
        assert np.isfinite(obs).all()


# -- the Gymnasium environments ------------------------------------------------------------
TASKS = ["locomotion", "tool", "heavy", "unreliable", "random"]


@FAST
@given(
    task=junk | st.sampled_from(TASKS) | st.integers(-2, 6),
    render_size=junk | st.integers(0, 40) | st.integers(4096, 4098),
)
def test_env_constructor(task, render_size):
    ok_task = (isinstance(task, str) and task in TASKS) or (is_int(task) and 0 <= int(task) < 5)
    ok_size = is_int(render_size) and 16 <= int(render_size) <= 4096
    env = expect(ok_task and ok_size, cwyc.ToolUseEnv, task=task, render_size=render_size,
                 error=cwyc.ConfigError)
    if env is not None:
        assert env.task in TASKS


_env = cwyc.ToolUseEnv("tool")
_env.reset(seed=0)


@FAST
@given(seed=junk | st.integers(0, 2**80))
def test_env_reset_seed(seed):
    ok = seed is None or (is_int(seed) and int(seed) >= 0)
    out = expect(ok, _env.reset, seed=seed, name="seed", error=cwyc.ConfigError)
    if out is not None:
        obs, info = out
        assert _env.observation_space.contains(obs)
        np.testing.assert_array_equal(obs[_env.goal_slice], info["goal"])


@FAST
@given(action=actions)
def test_env_step_action(action):
    if _env._t >= 100:
        _env.reset(seed=0)
    out = expect(_valid_action(action, (2,)), _env.step, action, error=cwyc.ActionError)
    if out is not None:
        assert np.isfinite(out[0]).all() and math.isfinite(out[1])


@FAST
@given(num_envs=junk | st.integers(-3, 5) | st.integers(4097, 2**70))
def test_vector_env_num_envs(num_envs):
    ok = is_int(num_envs) and 1 <= int(num_envs) <= 4096
    venv = expect(ok, cwyc.ToolUseVectorEnv, num_envs, name="num_envs", error=cwyc.ConfigError)
    if venv is not None:
        assert venv.num_envs == int(num_envs)


_venv = cwyc.ToolUseVectorEnv(3, task="heavy")
_venv.reset(seed=0)


@FAST
@given(actions=st.one_of(
    hnp.arrays(_dtypes, hnp.array_shapes(min_dims=0, max_dims=3, min_side=1, max_side=4)),
    hnp.arrays(np.float64, (3, 2), elements=st.floats(allow_nan=True, allow_infinity=True)),
    junk,
))
def test_vector_env_step_actions(actions):
    out = expect(_valid_action(actions, (3, 2)), _venv.step, actions, error=cwyc.ActionError)
    if out is not None:
        obs, reward, terminated, truncated, info = out
        assert obs.shape == (3, 18) and np.isfinite(reward).all()
        assert info["_is_success"].all()


@FAST
@given(seed=junk | st.integers(0, 2**70) | st.lists(st.none() | st.integers(-1, 5) | st.floats(), min_size=2, max_size=4))
def test_vector_env_reset_seed(seed):
    def ok_one(s):
        return s is None or (is_int(s) and int(s) >= 0)

    ok = ok_one(seed) or (isinstance(seed, list) and len(seed) == 3 and all(ok_one(s) for s in seed))
    out = expect(ok, _venv.reset, seed=seed, name="seed", error=cwyc.ConfigError)
    if out is not None:
        obs, info = out
        assert _venv.observation_space.contains(obs)
        if is_int(seed):
            first = cwyc.ToolUseEnv("heavy").reset(seed=int(seed) + 2)[0]
            np.testing.assert_array_equal(obs[2], first)


# -- training: arguments rejected before anything is written -------------------------------
BAD_TRAIN = {
    "steps": (junk | st.integers(-3, 0) | st.just(2**64)).filter(
        lambda v: v is not None and not (is_int(v) and 1 <= int(v) <= U64)),
    "seed": (junk | st.integers(-3, -1)).filter(
        lambda v: v is not None and not (is_int(v) and 0 <= int(v) <= U64)),
    "threads": (junk | st.integers(-1, 0) | st.integers(257, 10**9)).filter(
        lambda v: v is not None and not (is_int(v) and 1 <= int(v) <= 256)),
    "max_cycles": junk.filter(lambda v: v is not None and not (is_int(v) and 0 <= int(v) <= U64)),
    "progress": junk.filter(lambda v: not isinstance(v, (bool, np.bool_))),
    "resume": (junk | st.text(max_size=8)).filter(lambda v: v not in ("never", "auto", "required")),
    "preset": (junk | st.text(max_size=8)).filter(
        lambda v: v is not None and v not in [n for n, _ in cwyc.presets()]),
    "env": (junk | st.text(max_size=8)).filter(lambda v: v is not None and v not in ("tool-use", "distractor")),
    "overrides": st.one_of(
        junk.filter(lambda v: v is not None and not isinstance(v, dict)),
        st.dictionaries(st.sampled_from(["agent.rollouts", "agent.sac.hidden", "env.episode_len"]),
                        st.integers(10**7, 10**12) | st.lists(st.just(10**7), min_size=1, max_size=2),
                        min_size=1, max_size=1),
        st.dictionaries(st.text(max_size=5).map(lambda k: "no_such." + k), st.integers(), min_size=1, max_size=2),
        st.dictionaries(st.just("agent"), st.dictionaries(st.integers(), st.integers(), min_size=1), min_size=1),
    ),
    "run_dir": st.one_of(st.integers(), st.floats(), st.binary(max_size=3), st.lists(st.text(max_size=2), max_size=2),
                         st.just("")),
}
NAMES = {"overrides": ("overrides", "agent.", "env.", "no_such", "unknown")}


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("props")


@settings(FAST, max_examples=max(60, EXAMPLES))
@given(data=st.data())
def test_train_rejects_bad_arguments_before_writing_anything(scratch, data):
    name = data.draw(st.sampled_from(sorted(BAD_TRAIN)), label="argument")
    value = data.draw(BAD_TRAIN[name], label=name)
    run_dir = scratch / uuid.uuid4().hex
    kwargs = {"steps": 10, "run_dir": run_dir, name: value}
    _, err = call(cwyc.train, **kwargs)
    assert isinstance(err, cwyc.ConfigError), err
    msg = str(err)
    assert any(n in msg for n in NAMES.get(name, (name,))), (name, msg)
    assert not run_dir.exists()


@FAST
@given(
    steps=junk | st.integers(1, 10**9),
    seed=junk | st.integers(0, 10**9),
    overrides=junk | st.dictionaries(
        st.sampled_from(["agent.rollouts", "agent.sac.lr", "env.episode_len", "agent.sac.hidden", "seed", "x"]),
        junk | st.integers(1, 64) | st.lists(st.integers(1, 64), max_size=3),
        max_size=2,
    ),
)
def test_resolve_config_is_a_string_or_a_config_error(steps, seed, overrides):
    out, err = call(cwyc.resolve_config, steps=steps, seed=seed, overrides=overrides)
    if err is None:
        assert isinstance(out, str) and "preset" in out
    else:
        assert isinstance(err, cwyc.ConfigError), err
    bad_seed = not (seed is None or (is_int(seed) and 0 <= int(seed) <= U64))
    if not bad_seed and not (steps is None or (is_int(steps) and int(steps) >= 1)):
        assert err is not None and "steps" in str(err)
    if bad_seed:
        assert err is not None and "seed" in str(err)


# -- analyses and logs ---------------------------------------------------------------------
@FAST
@given(
    which=st.sampled_from(["value", "reach", "eval"]),
    count=junk | st.integers(-2, 3) | st.integers(10**4, 10**9),
)
def test_analysis_counts(scratch, which, count):
    d = scratch  # no checkpoint: valid counts fail with RunDirError
    if which == "value":
        _, err = call(cwyc.goal_value_map, d, "tool", "heavy", grid=count)
        ok, name = is_int(count) and 1 <= int(count) <= 1000, "grid"
    elif which == "reach":
        _, err = call(cwyc.reachability, d, starts=count)
        ok, name = is_int(count) and 1 <= int(count) <= 1000, "starts"
    else:
        _, err = call(cwyc.evaluate, d, episodes=count)
        ok, name = is_int(count) and 1 <= int(count) <= 10_000, "episodes"
    assert err is not None
    if ok:
        assert isinstance(err, cwyc.RunDirError), err
    else:
        assert isinstance(err, cwyc.ConfigError) and name in str(err), err


@pytest.fixture(scope="module")
def small_log(tiny_run, tmp_path_factory):
    src = tiny_run[0] / "log.mcap"
    dst = tmp_path_factory.mktemp("small") / "log.mcap"
    messages, _ = cwyc._cwyc.read_log_messages(str(src), ["/meta", "/competence", "/planner"])
    cwyc._cwyc._write_raw_log(str(dst), [(t, ts, j.encode()) for _, t, ts, j in messages])
    return dst


KEYS = ["meta", "competence", "allocation", "planner", "rollouts", "surprise", "losses", "weights",
        "timing", "arena"]


@FAST
@given(topics=junk | st.sampled_from(KEYS + ["/" + k for k in KEYS] + ["/goal_proposal/weights"])
       | st.lists(st.sampled_from(KEYS) | st.text(max_size=4) | st.integers(), max_size=3),
       arena=st.booleans() | junk)
def test_read_log_topics(small_log, topics, arena):
    log, err = call(cwyc.read_log, small_log, topics=topics, arena=arena)
    if err is None:
        assert set(log) <= set(KEYS)
        if isinstance(topics, str):
            assert len(set(log) - {"arena"}) <= 1  # one topic, not its characters
    else:
        assert isinstance(err, cwyc.ConfigError), err
        assert any(w in str(err) for w in ("topic", "arena")), err
