"""Bad Python arguments: a cwyc exception naming the argument, never a builtin one, a silent
coercion or an aborted process; sizes and counts are bounded with the range in the message."""

import numpy as np
import pytest

import cwyc
from cwyc import _cwyc


# -- types: a bool is not an int, a float is not an int, a string is not a number -----------
@pytest.mark.parametrize("steps", [1.5, True, "16000", 0, -5, 2**64, [10]])
def test_train_steps_must_be_a_positive_integer(tmp_path, steps):
    with pytest.raises(cwyc.ConfigError, match="steps"):
        cwyc.train(steps=steps, run_dir=tmp_path / "r")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("seed", [1.9, False, "3", -1, 2**64])
def test_train_seed_must_be_an_unsigned_64_bit_integer(tmp_path, seed):
    with pytest.raises(cwyc.ConfigError, match="seed"):
        cwyc.train(steps=10, seed=seed, run_dir=tmp_path / "r")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"overrides": [("agent.rollouts", 2)]}, "overrides"),
        ({"overrides": "agent.rollouts=2"}, "overrides"),
        ({"overrides": {3: 1}}, "overrides"),
        ({"overrides": {"agent": {1: 2}}}, "overrides"),
        ({"overrides": {"agent.rollouts": object()}}, "agent.rollouts"),
        ({"threads": 1.0}, "threads"),
        ({"threads": True}, "threads"),
        ({"threads": 0}, "threads"),
        ({"max_cycles": -1}, "max_cycles"),
        ({"max_cycles": 2.0}, "max_cycles"),
        ({"progress": 1}, "progress"),
        ({"progress": "yes"}, "progress"),
        ({"resume": None}, "resume"),
        ({"resume": "sometimes"}, "resume"),
        ({"preset": 3}, "preset"),
        ({"env": ["tool-use"]}, "env"),
        ({"run_dir": 3}, "run_dir"),
        ({"config": 3}, "config"),
    ],
)
def test_train_arguments_of_the_wrong_type(tmp_path, kwargs, name):
    kwargs.setdefault("run_dir", tmp_path / "r")
    with pytest.raises(cwyc.ConfigError, match=name):
        cwyc.train(steps=10, **kwargs)
    assert not (tmp_path / "r").exists()


def test_a_missing_config_file_is_a_config_error_naming_it(tmp_path):
    with pytest.raises(cwyc.ConfigError, match="nope.toml"):
        cwyc.resolve_config(config=tmp_path / "nope.toml")


def test_resolve_config_checks_like_train():
    with pytest.raises(cwyc.ConfigError, match="steps"):
        cwyc.resolve_config(steps=True)
    with pytest.raises(cwyc.ConfigError, match="overrides"):
        cwyc.resolve_config(overrides=["steps=3"])
    assert "seed = 3" in cwyc.resolve_config(seed=np.int64(3))


@pytest.mark.parametrize("task", [1.0, True, -1, 5, "hammer", None, [1]])
def test_env_task_must_be_a_name_or_an_index(task):
    with pytest.raises(cwyc.ConfigError, match="task"):
        cwyc.ToolUseEnv(task=task)


def test_env_task_by_index_and_numpy_integer():
    assert cwyc.ToolUseEnv(task=1).task == "tool"
    assert cwyc.ToolUseEnv(task=np.int64(2)).task == "heavy"


@pytest.mark.parametrize("kwargs, name", [
    ({"render_size": 0}, "render_size"),
    ({"render_size": 15}, "render_size"),
    ({"render_size": 10**6}, "render_size"),
    ({"render_size": 64.0}, "render_size"),
    ({"render_size": True}, "render_size"),
    ({"render_mode": "human"}, "render_mode"),
    ({"render_mode": 1}, "render_mode"),
    ({"preset": 3}, "preset"),
    ({"config": b"x"}, "config"),
])
def test_env_constructor_arguments(kwargs, name):
    with pytest.raises(cwyc.ConfigError, match=name):
        cwyc.ToolUseEnv(**kwargs)


@pytest.mark.parametrize("seed", [-1, True, 1.5, "0", 2**64, [1]])
def test_arena_reset_seed(seed):
    with pytest.raises(cwyc.ConfigError, match="seed"):
        cwyc.Arena().reset(seed)


def test_arena_accepts_numpy_integers_and_array_likes():
    arena = cwyc.Arena()
    np.testing.assert_array_equal(arena.reset(np.uint64(7)), cwyc.Arena().reset(7))
    a = arena.step([0.5, -0.5])  # a list, float64
    b = cwyc.Arena()
    b.reset(7)
    np.testing.assert_array_equal(a, b.step(np.array([0.5, -0.5], dtype=np.float32)))
    # Finite values beyond float32 are forces beyond the clip, not an error.
    assert np.isfinite(arena.step(np.array([1e300, -1e300]))).all()


@pytest.mark.parametrize("action, match", [
    (np.zeros((1, 2), np.float32), "1-d"),
    (np.array([True, False]), "real numbers"),
    (np.array([1 + 1j, 0]), "real numbers"),
    (["a", "b"], "real numbers"),
    ([[1.0], [2.0, 3.0]], "real numbers"),
    (np.array([np.nan, 0.0]), "not finite"),
    (np.array([0.0, np.inf]), "not finite"),
])
def test_arena_step_action_errors(action, match):
    arena = cwyc.Arena()
    arena.reset(0)
    with pytest.raises(cwyc.ActionError, match=match):
        arena.step(action)


@pytest.mark.parametrize("call, name", [
    (lambda a: a.goal(True), "task"),
    (lambda a: a.goal(1.0), "task"),
    (lambda a: a.goal(-1), "task"),
    (lambda a: a.render(32, 99), "highlight"),
    (lambda a: a.render(32, True), "highlight"),
    (lambda a: a.render("32"), "size"),
    (lambda a: cwyc.Arena(3), "preset"),
    (lambda a: cwyc.Arena(config=3), "config"),
])
def test_arena_method_arguments(call, name):
    arena = cwyc.Arena()
    arena.reset(0)
    with pytest.raises(cwyc.ConfigError, match=name):
        call(arena)


def test_vector_env_actions_of_the_wrong_shape_or_type():
    venv = cwyc.ToolUseVectorEnv(3, task="tool")
    venv.reset(seed=0)
    for bad in [np.zeros(2, np.float32), np.zeros((2, 2)), np.zeros((3, 3)), [[0, 0]] * 4]:
        with pytest.raises(cwyc.ActionError, match=r"shape \(3, 2\)"):
            venv.step(bad)
    with pytest.raises(cwyc.ActionError, match="real numbers"):
        venv.step(np.zeros((3, 2), dtype=bool))
    venv.step(np.zeros((3, 2), dtype=np.int64))  # integers and float64 are converted
    venv.step(np.zeros((3, 2)).tolist())


@pytest.mark.parametrize("num_envs", [0, -1, 2.0, True, "4", None])
def test_vector_env_num_envs_type(num_envs):
    with pytest.raises(cwyc.ConfigError, match="num_envs"):
        cwyc.ToolUseVectorEnv(num_envs)


@pytest.mark.parametrize("kwargs, name", [
    ({"seed": -1}, "seed"),
    ({"seed": 1.5}, "seed"),
    ({"seed": True}, "seed"),
    ({"seed": [0, 1]}, "seed"),
    ({"seed": [0, -1, 2]}, r"seed\[1\]"),
    ({"options": [1]}, "options"),
    ({"options": {"reset_mask": [True] * 3}}, "reset_mask"),
    ({"options": {"reset_mask": np.zeros(3, bool)}}, "reset_mask"),
])
def test_vector_env_reset_arguments(kwargs, name):
    venv = cwyc.ToolUseVectorEnv(3)
    with pytest.raises(cwyc.ConfigError, match=name):
        venv.reset(**kwargs)


@pytest.mark.parametrize("seed", [-1, 1.5, True, "0"])
def test_env_reset_seed(seed):
    with pytest.raises(cwyc.ConfigError, match="seed"):
        cwyc.ToolUseEnv().reset(seed=seed)


def test_read_log_topics_as_one_string(tiny_run):
    log = cwyc.read_log(tiny_run[0], topics="competence")
    assert set(log) == {"competence"}
    assert set(cwyc.read_log(tiny_run[0], topics="/planner")) == {"planner"}
    assert set(cwyc.read_log(tiny_run[0], topics=("competence", "competence"))) == {"competence"}


@pytest.mark.parametrize("kwargs, name", [
    ({"topics": 3}, "topics"),
    ({"topics": b"competence"}, "topics"),
    ({"topics": ["competence", 3]}, "topics"),
    ({"topics": "c"}, "unknown topic"),
    ({"arena": 1}, "arena"),
])
def test_read_log_argument_errors(tiny_run, kwargs, name):
    with pytest.raises(cwyc.ConfigError, match=name):
        cwyc.read_log(tiny_run[0], **kwargs)


def test_read_log_path_type():
    with pytest.raises(cwyc.ConfigError, match="path"):
        cwyc.read_log(3)


def test_override_helpers_raise_config_errors():
    from cwyc.training import override_sets, toml_literal

    with pytest.raises(cwyc.ConfigError):
        toml_literal(object())
    with pytest.raises(cwyc.ConfigError, match="overrides"):
        override_sets({3: 1})
    assert toml_literal(np.array([1, 2])) == "[1, 2]"
    assert toml_literal(np.float32(0.5)) == "0.5"
    loop: list = []
    loop.append(loop)
    with pytest.raises(cwyc.ConfigError, match="x"):
        override_sets({"x": loop})


# -- bounds: every size and count has a range, checked before anything is allocated -------
def test_limits_are_exported_and_documented():
    assert cwyc.LIMITS["render_size"] == (16, 4096)
    assert cwyc.LIMITS["num_envs"] == (1, 4096)
    assert cwyc.LIMITS["value_grid"] == (1, 1000)
    assert cwyc.LIMITS["reachability_grid"] == (1, 100)
    assert cwyc.LIMITS["threads"] == (1, 256)
    import pathlib

    doc = (pathlib.Path(__file__).resolve().parents[3] / "docs" / "python.md").read_text()
    for name, (lo, hi) in cwyc.LIMITS.items():
        assert f"`{name}`" in doc, name


def test_huge_render_sizes_are_rejected_with_the_range():
    arena = cwyc.Arena()
    arena.reset(0)
    with pytest.raises(cwyc.ConfigError, match=r"size must be an integer in \[16, 4096\]"):
        arena.render(10**6)
    assert arena.render(16).shape == (16, 16, 3)


def test_huge_env_render_sizes_are_rejected_with_the_range():
    with pytest.raises(cwyc.ConfigError, match=r"render_size must be an integer in \[16, 4096\]"):
        cwyc.ToolUseEnv(render_mode="rgb_array", render_size=10**6)


def test_huge_env_counts_are_rejected_before_allocating():
    with pytest.raises(cwyc.ConfigError, match=r"num_envs must be an integer in \[1, 4096\]"):
        cwyc.ToolUseVectorEnv(10**6)
    with pytest.raises(cwyc.ConfigError, match=r"\[1, 4096\]"):
        cwyc.VecArena(10**6)
    with pytest.raises(cwyc.ConfigError, match=r"\[1, 4096\]"):
        cwyc.VecArena(2**80)


def test_analysis_sizes_are_bounded(tmp_path):
    # An empty directory: valid arguments would fail with RunDirError (no checkpoint), so a
    # ConfigError shows the bound was checked first.
    with pytest.raises(cwyc.ConfigError, match=r"grid must be an integer in \[1, 1000\]"):
        cwyc.goal_value_map(tmp_path, "tool", "heavy", grid=10**5)
    with pytest.raises(cwyc.ConfigError, match=r"grid.*\[1, 1000\]"):
        _cwyc.goal_value_map(str(tmp_path), "tool", "heavy", grid=10**5)
    with pytest.raises(cwyc.ConfigError, match=r"grid.*\[1, 100\]"):
        cwyc.reachability(tmp_path, grid=10**5)
    with pytest.raises(cwyc.ConfigError, match=r"starts.*\[1, 1000\]"):
        cwyc.reachability(tmp_path, starts=10**9)
    with pytest.raises(cwyc.ConfigError, match=r"threads.*\[1, 256\]"):
        cwyc.reachability(tmp_path, threads=10**6)
    with pytest.raises(cwyc.ConfigError, match=r"threads.*\[1, 256\]"):
        _cwyc.reachability_map(str(tmp_path), threads=10**6)
    with pytest.raises(cwyc.ConfigError, match=r"episodes.*\[1, 10000\]"):
        cwyc.evaluate(tmp_path, episodes=10**7)
    with pytest.raises(cwyc.ConfigError, match=r"episodes"):
        _cwyc.evaluate(str(tmp_path), episodes=2.0)
    with pytest.raises(cwyc.ConfigError, match="stochastic"):
        cwyc.evaluate(tmp_path, stochastic=1)
    with pytest.raises(cwyc.RunDirError):
        cwyc.goal_value_map(tmp_path, "tool", "heavy", grid=3)


@pytest.mark.parametrize("key, value", [
    ("agent.rollouts", 10**6),
    ("env.episode_len", 10**12),
    ("agent.sac.hidden", [10**6, 10**6]),
    ("agent.sac.hidden", [8] * 40),
    ("agent.sac.batch_size", 10**9),
    ("agent.forward_model.hidden", [10**6]),
    ("agent.goal_proposal.batch_size", 10**12),
    ("env.half_size", 1e30),
    ("env.physics.gravity", 1e30),
])
def test_config_sizes_that_would_abort_are_bounded(tmp_path, key, value):
    # The arena's own checks name the key within its table (`env: … half_size: …`), readably.
    want = key.removeprefix("env.").replace(".", r"\.")
    with pytest.raises(cwyc.ConfigError, match=want) as e:
        cwyc.resolve_config(overrides={key: value})
    assert len(str(e.value)) < 200, e.value
    with pytest.raises(cwyc.ConfigError, match=want):
        cwyc.train(steps=10, run_dir=tmp_path / "r", overrides={key: value})
    assert not (tmp_path / "r").exists()


def test_figures_arguments(tmp_path):
    from cwyc.figures import make_figures

    with pytest.raises(cwyc.ConfigError, match="value_grid"):
        make_figures([tmp_path], tmp_path / "out", value_grid=10**5)
    with pytest.raises(cwyc.ConfigError, match="top"):
        make_figures([tmp_path], tmp_path / "out", top=0)
    with pytest.raises(cwyc.ConfigError, match="run_dirs"):
        make_figures([], tmp_path / "out")


def test_deep_or_self_containing_overrides_are_config_errors():
    deep = inner = {}
    for _ in range(2000):
        inner["a"] = {}
        inner = inner["a"]
    inner["lr"] = 1e-3
    with pytest.raises(cwyc.ConfigError, match="nested deeper than"):
        cwyc.resolve_config(overrides={"agent": deep})
    loop = {}
    loop["x"] = loop
    with pytest.raises(cwyc.ConfigError, match="contains itself"):
        cwyc.resolve_config(overrides={"agent": loop})
