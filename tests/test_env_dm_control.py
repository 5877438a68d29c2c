"""Tests for the goal-conditioned dm-control tasks (torchrl_gofar.envs.dm_control_tasks).

The goal functions are checked against dm-control's own computation on the
raw suite physics (``Physics.finger_to_target_dist``, ``Physics.site_distance``
and ``rewards.tolerance``), in float64, including states placed exactly on
the success boundary.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from torchrl_gofar.envs import available_tasks, check_goal_env, get_task, make_env
from torchrl_gofar.envs import dm_control_tasks as dmc

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # GLFW complains without a display
    from dm_control.suite import manipulator, reacher
    from dm_control.utils import rewards

TASKS = ["DMCReacher", "DMCBringBall"]


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.array(x, dtype=np.float64))


@pytest.fixture(scope="module")
def raw_reacher():
    envs = {d: dmc._load_suite("reacher", d, 0) for d in ("easy", "hard")}
    for env in envs.values():
        env.reset()  # sets the target size of the variant
    return envs


@pytest.fixture(scope="module")
def raw_manipulator():
    env = dmc.RAW_FACTORIES["DMCBringBall"]()
    env.reset()
    return env


# -- registry and key contract ---------------------------------------------------
def test_registered():
    assert set(TASKS) <= set(available_tasks())
    reacher_task, bring = get_task("DMCReacher"), get_task("DMCBringBall")
    assert (reacher_task.obs_dim, reacher_task.goal_dim, reacher_task.action_dim) == (4, 2, 2)
    assert (bring.obs_dim, bring.goal_dim, bring.action_dim) == (40, 2, 5)
    assert reacher_task.max_steps == dmc.REACHER_MAX_STEPS == 50
    assert bring.max_steps == dmc.BRING_BALL_MAX_STEPS == 300
    assert reacher_task.return_offset == bring.return_offset == 1.0


@pytest.mark.parametrize("name", TASKS)
@pytest.mark.parametrize("num_envs", [1, 2])
def test_contract(name, num_envs):
    task = get_task(name)
    env = make_env(name, num_envs=num_envs, seed=0)
    td = check_goal_env(env, task)
    assert set(td.get(("next", "reward")).unique().tolist()) <= {-1.0, 0.0}
    assert not td.get(("next", "terminated")).any()
    if num_envs == 2:  # copies are seeded differently: different targets
        goals = td.get("desired_goal")[:, 0]
        assert not torch.equal(goals[0], goals[1])
    env.close()


def test_constants_match_suite(raw_reacher, raw_manipulator):
    assert dmc._REACHER_TARGET_SIZE == {"easy": reacher._BIG_TARGET, "hard": reacher._SMALL_TARGET}
    for difficulty, env in raw_reacher.items():
        size = env.physics.named.model.geom_size
        assert size["finger", 0] == dmc._REACHER_FINGER_RADIUS
        # the suite's radius, summed as Reacher.get_reward sums it
        assert size[["target", "finger"], 0].sum() == dmc.reacher_threshold(difficulty)
    body_pos = raw_reacher["hard"].physics.named.model.body_pos
    assert body_pos["hand", "x"] == body_pos["finger", "x"] == dmc._REACHER_LINK
    wrist = raw_reacher["hard"].physics.named.model.jnt_range["wrist"]
    np.testing.assert_allclose(wrist, [-dmc._REACHER_WRIST_LIMIT, dmc._REACHER_WRIST_LIMIT])
    assert dmc.reacher_threshold("hard") == 0.025
    assert dmc.reacher_threshold("easy") == 0.05 + 0.01

    assert manipulator._CLOSE == dmc._MANIPULATOR_CLOSE
    physics = raw_manipulator.physics
    assert physics.named.model.body_pos["target_ball", "y"] == dmc._MANIPULATOR_TARGET_Y
    assert physics.named.data.site_xpos["ball", "y"] == 0.0
    assert physics.named.data.site_xpos["target_ball", "y"] == dmc._MANIPULATOR_TARGET_Y


# -- goal functions against the suite's own computation (float64) -------------------
def _reacher_state(physics, qpos, target_xy):
    physics.named.data.qpos[:] = qpos
    physics.named.model.geom_pos["target", ["x", "y"]] = target_xy
    physics.forward()
    finger = physics.named.data.geom_xpos["finger", :2].copy()
    target = physics.named.data.geom_xpos["target", :2].copy()
    return finger, target


def _reacher_compare(env, fns, finger, target):
    """(suite distance, suite success) after checking our float64 fns agree."""
    physics = env.physics
    reward_fn, success_fn, distance_fn = fns
    radii = physics.named.model.geom_size[["target", "finger"], 0].sum()
    d = physics.finger_to_target_dist()
    suite_success = rewards.tolerance(d, (0, radii)) == 1.0
    assert (env.task.get_reward(physics) == 1.0) == suite_success
    ag, dg = _t(finger), _t(target)
    assert distance_fn(ag, dg).item() == d
    assert bool(success_fn(ag, dg)) == suite_success
    assert reward_fn(ag, dg).item() == (0.0 if suite_success else -1.0)
    return d, suite_success


@pytest.mark.parametrize("difficulty", ["easy", "hard"])
def test_reacher_goal_fns_match_suite_random(raw_reacher, difficulty):
    env = raw_reacher[difficulty]
    fns = dmc.reacher_goal_fns(difficulty)
    threshold = dmc.reacher_threshold(difficulty)
    rng = np.random.default_rng(1)
    outcomes = []
    for _ in range(400):
        qpos = [rng.uniform(-np.pi, np.pi), rng.uniform(-2.7, 2.7)]
        physics = env.physics
        _reacher_state(physics, qpos, [0.0, 0.0])
        finger = physics.named.data.geom_xpos["finger", :2].copy()
        # targets at 0 .. 2 thresholds from the fingertip
        angle, radius = rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * threshold)
        offset = radius * np.array([np.cos(angle), np.sin(angle)])
        finger, target = _reacher_state(physics, qpos, finger + offset)
        outcomes.append(_reacher_compare(env, fns, finger, target)[1])
    assert 0.3 < np.mean(outcomes) < 0.7


def _sweep_across(evaluate, x, outward, limit=100_000):
    """Step ``x`` by ulps from strictly inside to strictly outside the boundary.

    ``evaluate(x) -> (d, radius)``; returns the list of ``d - radius`` signs seen.
    """
    inward = -outward
    for _ in range(limit):  # move inside first
        d, radius = evaluate(x)
        if d < radius:
            break
        x = np.nextafter(x, inward)
    signs = [-1]
    for _ in range(limit):
        x = np.nextafter(x, outward)
        d, radius = evaluate(x)
        signs.append(int(np.sign(d - radius)))
        if signs[-3:] == [1, 1, 1]:
            return signs
    raise AssertionError("the sweep did not cross the boundary")


@pytest.mark.parametrize("difficulty", ["easy", "hard"])
def test_reacher_goal_fns_match_suite_at_threshold(raw_reacher, difficulty):
    """Targets swept one ulp at a time across the suite's radius, through d == radius."""
    env = raw_reacher[difficulty]
    physics = env.physics
    fns = dmc.reacher_goal_fns(difficulty)
    radii = physics.named.model.geom_size[["target", "finger"], 0].sum()
    for qpos, angle in [([0.3, 1.0], 1.55), ([-2.0, -0.5], 1.56), ([1.0, 2.0], -1.58)]:
        _reacher_state(physics, qpos, [0.0, 0.0])
        finger = physics.named.data.geom_xpos["finger", :2].copy()
        # Nearly along y, so that one ulp of the target's x moves d by less
        # than one ulp of the radius: the sweep hits d == radius exactly.
        ty = finger[1] + radii * math.sin(angle)

        def evaluate(tx, qpos=qpos, ty=ty):
            f, g = _reacher_state(physics, qpos, [tx, ty])
            d, success = _reacher_compare(env, fns, f, g)
            assert success == (d <= radii)  # the boundary counts as success
            return d, radii

        outward = np.inf if math.cos(angle) > 0 else -np.inf
        signs = _sweep_across(evaluate, finger[0] + radii * math.cos(angle), outward)
        assert {-1, 0, 1} <= set(signs), signs  # inside, exactly on, outside


def _ball_state(physics, ball_xz, target_xz):
    physics.named.model.body_pos["target_ball", ["x", "z"]] = target_xz
    # slide joints with ref .4: qpos is the world coordinate
    physics.named.data.qpos[["ball_x", "ball_z"]] = ball_xz
    physics.forward()
    sites = physics.named.data.site_xpos
    return sites["ball", ::2].copy(), sites["target_ball", ::2].copy()


def _ball_compare(env, fns, ball, target):
    physics = env.physics
    reward_fn, success_fn, distance_fn = fns
    d = physics.site_distance("ball", "target_ball")
    suite_success = rewards.tolerance(d, (0, manipulator._CLOSE)) == 1.0
    ag, dg = _t(ball), _t(target)
    assert distance_fn(ag, dg).item() == d
    assert bool(success_fn(ag, dg)) == suite_success
    assert reward_fn(ag, dg).item() == (0.0 if suite_success else -1.0)
    return d, suite_success


def test_bring_ball_goal_fns_match_suite(raw_manipulator):
    env = raw_manipulator
    physics = env.physics
    fns = dmc.bring_ball_goal_fns()
    rng = np.random.default_rng(2)
    outcomes = []
    for _ in range(300):
        target = np.array([rng.uniform(-0.4, 0.4), rng.uniform(0.1, 0.4)])
        angle, radius = rng.uniform(0, 2 * np.pi), rng.uniform(0, 0.02)
        ball, target = _ball_state(
            physics, target + radius * np.array([np.cos(angle), np.sin(angle)]), target
        )
        d, success = _ball_compare(env, fns, ball, target)
        outcomes.append(success)
        # the suite's shaped reward is 1 inside (and only inside, away from rounding)
        if abs(d - manipulator._CLOSE) > 1e-6:
            assert (env.task.get_reward(physics) == 1.0) == success
    assert 0.3 < np.mean(outcomes) < 0.7
    # the in-plane radius of success is sqrt(0.01^2 - 0.001^2), not 0.01
    planar = math.sqrt(0.01**2 - 0.001**2)
    for r, expected in [(planar - 1e-9, True), (planar + 1e-9, False), (0.0099999, False)]:
        ball, target = _ball_state(physics, [0.1 + r, 0.3], [0.1, 0.3])
        assert _ball_compare(env, fns, ball, target)[1] == expected


def test_bring_ball_goal_fns_near_threshold(raw_manipulator):
    """One-ulp sweeps of the ball across the suite's boundary agree with dm-control."""
    env = raw_manipulator
    fns = dmc.bring_ball_goal_fns()
    radius = math.sqrt(dmc._MANIPULATOR_CLOSE**2 - dmc._MANIPULATOR_TARGET_Y**2)
    for target, angle in [([0.1, 0.3], 1.5), ([-0.3, 0.2], -1.6), ([0.2, 0.15], 3.0)]:
        bz = target[1] + radius * math.sin(angle)

        def evaluate(bx, target=target, bz=bz):
            ball, tgt = _ball_state(env.physics, [bx, bz], target)
            return _ball_compare(env, fns, ball, tgt)[0], manipulator._CLOSE

        outward = np.inf if math.cos(angle) > 0 else -np.inf
        signs = _sweep_across(evaluate, target[0] + radius * math.cos(angle), outward)
        assert {-1, 1} <= set(signs), signs


def _suite_norm_rows(vectors: np.ndarray) -> np.ndarray:
    """Row-wise distance as the suite computes it: ``np.linalg.norm`` of one vector
    (reacher.py line 70; manipulator.py ``site_distance`` norms a (1, 3) array,
    which numpy ravels to the same 1-D computation)."""
    return np.array([np.linalg.norm(v) for v in vectors])


def _exact_threshold_rows(make_diff, free_cols, thr, n, seed):
    """Random-direction pairs, nudged one ulp at a time (in ``free_cols``) until the
    suite's d == thr; the rows that never hit it exactly are dropped."""
    rng = np.random.default_rng(seed)
    ag, dg = make_diff(rng, n)
    for _ in range(300):
        d = _suite_norm_rows(ag - dg)
        off = np.nonzero(d != thr)[0]
        if off.size == 0:
            break
        cols = rng.choice(free_cols, size=off.size)
        away = ag[off, cols] > dg[off, cols]
        grow = d[off] < thr
        ag[off, cols] = np.nextafter(ag[off, cols], np.where(away == grow, np.inf, -np.inf))
    keep = _suite_norm_rows(ag - dg) == thr
    return ag[keep], dg[keep]


@pytest.mark.parametrize("name", TASKS)
def test_goal_fns_batched_at_threshold_general_direction(name):
    """Batched float64 goal fns on pairs exactly at the suite's threshold."""
    task = get_task(name)
    if name == "DMCReacher":
        thr = dmc.reacher_threshold()

        def make(rng, n):
            dg = rng.uniform(-0.2, 0.2, size=(n, 2))
            angle = rng.uniform(0, 2 * np.pi, n)
            return dg + thr * np.stack([np.cos(angle), np.sin(angle)], 1), dg

        ag, dg = _exact_threshold_rows(make, [0, 1], thr, 1500, seed=3)
    else:
        thr = dmc._MANIPULATOR_CLOSE
        planar = math.sqrt(thr**2 - dmc._MANIPULATOR_TARGET_Y**2)

        def make(rng, n):  # 3-D site positions (x, y, z): ball at y = 0, target at 0.001
            dg = np.stack(
                [rng.uniform(-0.4, 0.4, n), np.full(n, 0.001), rng.uniform(0.1, 0.4, n)], 1
            )
            angle = rng.uniform(0, 2 * np.pi, n)
            ag = np.stack(
                [dg[:, 0] + planar * np.cos(angle), np.zeros(n), dg[:, 2] + planar * np.sin(angle)],
                1,
            )
            return ag, dg

        ag, dg = _exact_threshold_rows(make, [0, 2], thr, 1500, seed=3)
        ag, dg = ag[:, ::2].copy(), dg[:, ::2].copy()  # the (x, z) goals
    assert len(ag) > 1000
    ag, dg = torch.from_numpy(ag), torch.from_numpy(dg)
    assert (task.distance_fn(ag, dg) == thr).all()
    assert task.success_fn(ag, dg).all()
    assert (task.reward_fn(ag, dg) == 0).all()


# -- rollout data ----------------------------------------------------------------
def _suite_success(name, physics) -> bool:
    """dm-control's own success of the wrapped env's current state (float64)."""
    if name == "DMCReacher":
        radii = physics.named.model.geom_size[["target", "finger"], 0].sum()
        return rewards.tolerance(physics.finger_to_target_dist(), (0, radii)) == 1.0
    d = physics.site_distance("ball", "target_ball")
    return rewards.tolerance(d, (0, manipulator._CLOSE)) == 1.0


@pytest.mark.parametrize("name", TASKS)
def test_rollout_rewards_match_goal_fns(name):
    task = get_task(name)
    env = make_env(name, seed=4, max_steps=40)
    policy = dmc.reacher_scripted_policy if name == "DMCReacher" else None
    torch.manual_seed(0)
    tds = []
    for _ in range(3):
        td = env.reset()
        suite = []
        for _ in range(40):
            td = policy(td) if policy else env.rand_action(td)
            td = env.step(td)
            suite.append(_suite_success(name, env.base_env.physics))
            tds.append(td.clone())
            td = step_mdp(td)
        # the env's is_success is dm-control's (float32 goals: exact away from
        # a ~1e-8 m band around the threshold, which random states avoid)
        got = torch.stack([t.get(("next", "is_success")) for t in tds[-40:]]).flatten()
        assert got.tolist() == suite
    data = torch.stack(tds)
    ag, dg = data.get(("next", "achieved_goal")), data.get(("next", "desired_goal"))
    reward, success = data.get(("next", "reward")), data.get(("next", "is_success"))
    assert torch.equal(reward.squeeze(-1), task.reward_fn(ag, dg))
    assert torch.equal(success.squeeze(-1), task.success_fn(ag, dg))
    assert torch.equal(reward, success.float() - 1.0)
    assert torch.equal(data.get("desired_goal"), dg)  # the goal is fixed in an episode
    if name == "DMCReacher":
        assert success.any() and (~success).any()  # both outcomes were compared


def test_reacher_observation_determines_fingertip():
    """Forward kinematics of the observed joint angles gives the achieved goal."""
    env = make_env("DMCReacher", seed=1)
    td = env.rollout(30, break_when_any_done=False)
    q = td.get("observation")[..., :2].double()
    link = dmc._REACHER_LINK
    fk = torch.stack(
        [
            link * (torch.cos(q[..., 0]) + torch.cos(q.sum(-1))),
            link * (torch.sin(q[..., 0]) + torch.sin(q.sum(-1))),
        ],
        dim=-1,
    )
    torch.testing.assert_close(fk.float(), td.get("achieved_goal"), atol=1e-5, rtol=0)
    # the target is not in the observation but is the desired goal
    target = env.base_env.physics.named.data.geom_xpos["target", :2]
    torch.testing.assert_close(td.get("desired_goal")[-1], _t(target).float())


# -- seeding and truncation ------------------------------------------------------
@pytest.mark.parametrize("name", TASKS)
def test_seeding_reproduces_episode(name):
    def episode(seed):
        env = make_env(name, seed=seed, max_steps=15)
        torch.manual_seed(123)
        td = env.rollout(15)
        env.close()
        return td

    a, b, c = episode(7), episode(7), episode(8)
    assert (a == b).all()
    assert not torch.equal(a.get("desired_goal"), c.get("desired_goal"))
    # reseeding the same env replays its episodes
    env = make_env(name, max_steps=15)
    env.set_seed(7)
    torch.manual_seed(123)
    assert (env.rollout(15) == a).all()


@pytest.mark.parametrize("name", TASKS)
def test_truncation_at_max_steps(name):
    env = make_env(name, seed=0, max_steps=7)
    td = env.rollout(100, break_when_any_done=True)
    assert td.shape == (7,)
    truncated = td.get(("next", "truncated")).squeeze(-1)
    assert truncated.tolist() == [False] * 6 + [True]
    assert torch.equal(td.get(("next", "done")).squeeze(-1), truncated)
    assert not td.get(("next", "terminated")).any()
    # without breaking, the env restarts after max_steps steps
    td = env.rollout(16, break_when_any_done=False)
    assert td.get(("next", "step_count")).squeeze(-1).tolist() == list(range(1, 8)) * 2 + [1, 2]
    assert not torch.equal(td.get("desired_goal")[0], td.get("desired_goal")[8])
    # the default horizon is the task's
    td = make_env(name, seed=0).rollout(10**4)
    assert td.shape == (get_task(name).max_steps,)


def test_reacher_difficulty():
    with pytest.raises(ValueError, match="reacher_task"):
        make_env("DMCReacher", difficulty="easy")
    easy = dmc.reacher_task("easy")
    env = make_env(easy, seed=0)
    env.reset()
    assert env.base_env.physics.named.model.geom_size["target", 0] == reacher._BIG_TARGET
    ag, dg = torch.zeros(1, 2), torch.tensor([[0.06, 0.0]], dtype=torch.float64)
    assert easy.success_fn(ag.double(), dg) and not get_task("DMCReacher").success_fn(ag, dg)


# -- policies ----------------------------------------------------------------------
def test_reacher_scripted_and_random_success():
    """Measured over seeds 0..49 (docs/environments/dm_control.md)."""
    scripted = dmc.measure_success("DMCReacher", dmc.reacher_scripted_policy, episodes=50)
    random = dmc.measure_success("DMCReacher", None, episodes=50)
    assert scripted["final"] >= 0.9, scripted  # measured 1.00
    assert random["final"] <= 0.1, random  # measured 0.02
    assert scripted["final_distance"] < 0.01 < random["final_distance"]


@pytest.mark.parametrize("name", TASKS)
def test_raw_factories(name):
    env = dmc.RAW_FACTORIES[name]()
    spec = env.action_spec()
    assert spec.shape == (get_task(name).action_dim,)
    assert np.all(spec.minimum == -1) and np.all(spec.maximum == 1)
    env.reset()
    step = env.step(np.zeros(spec.shape))
    assert isinstance(step.reward, float) and step.observation
    assert env.physics is not None
