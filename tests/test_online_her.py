"""Online DDPG + HER: growing episodic buffer, DDPGLoss wiring, checkpoints, a short FetchReach run."""

from __future__ import annotations

import math
import pickle

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import DDPGLoss, SoftUpdate

from torchrl_gofar.data import EpisodicDataset
from torchrl_gofar.envs import get_task
from torchrl_gofar.networks import GoalNormalizer, make_goal_actor_critic
from torchrl_gofar.objectives.ddpg_her import HERDDPGLoss
from torchrl_gofar.online import (
    EpisodeReplayBuffer,
    HERPolicyFactory,
    load_her_checkpoint,
    load_her_policy,
    return_bounds,
    save_her_checkpoint,
    train_ddpg_her,
)

TASK = "FetchReach"  # obs 10, goal 3, action 4
OBS, GOAL, ACT = 10, 3, 4


def _episodes(uids: list[int], steps: int) -> TensorDict:
    """``[B, T]`` complete episodes whose contents encode (episode uid, step).

    ``observation = [uid, t, 0...]``, ``achieved_goal = [uid, t, 0]`` and
    ``("next", "achieved_goal") = [uid, t + 1, 0]``.
    """
    b = len(uids)
    uid = torch.tensor(uids, dtype=torch.float32)[:, None].expand(b, steps)
    t = torch.arange(steps, dtype=torch.float32).expand(b, steps)

    def enc(step):
        x = torch.zeros(b, steps, GOAL)
        x[..., 0], x[..., 1] = uid, step
        return x

    obs = torch.zeros(b, steps, OBS)
    obs[..., 0], obs[..., 1] = uid, t
    next_obs = obs.clone()
    next_obs[..., 1] += 1
    done = torch.zeros(b, steps, 1, dtype=torch.bool)
    done[:, -1] = True
    false = torch.zeros_like(done)
    goal = torch.full((b, steps, GOAL), -7.0)
    return TensorDict(
        {
            "observation": obs,
            "achieved_goal": enc(t),
            "desired_goal": goal,
            "action": torch.zeros(b, steps, ACT),
            "next": {
                "observation": next_obs,
                "achieved_goal": enc(t + 1),
                "desired_goal": goal,
                "reward": -torch.ones(b, steps, 1),
                "done": done,
                "truncated": done.clone(),
                "terminated": false,
                "is_success": false.clone(),
            },
        },
        batch_size=[b, steps],
    )


def test_growing_buffer_keeps_a_consistent_episode_index():
    steps, slots = 5, 3
    gen = torch.Generator().manual_seed(0)
    buf = EpisodeReplayBuffer(
        TASK,
        slots * steps + 2,
        batch_size=600,
        relabel_ratio=1.0,
        episode_length=steps,
        generator=gen,
    )
    assert buf.capacity == slots * steps and buf.max_episodes == slots
    task = get_task(TASK)
    slot_owner: dict[int, int] = {}
    for cycle in range(5):  # 10 episodes through 3 slots: wraps around several times
        uids = [2 * cycle, 2 * cycle + 1]
        rows = buf.extend(_episodes(uids, steps))
        for uid in uids:
            slot_owner[uid % slots] = uid
        assert rows.tolist() == [
            r for u in uids for r in range((u % slots) * steps, (u % slots + 1) * steps)
        ]
        assert (
            buf.num_episodes == min(2 * (cycle + 1), slots) and len(buf) == buf.num_episodes * steps
        )
        # the storage holds exactly the latest episode of every slot, in time order
        held = buf.data[: len(buf)]
        for slot, uid in slot_owner.items():
            rows_k = slice(slot * steps, (slot + 1) * steps)
            assert (held["observation"][rows_k, 0] == uid).all()
            assert held["step"][rows_k].tolist() == list(range(steps))
            assert (held["episode"][rows_k] == slot).all()
        # the relabel index covers exactly the filled slots
        assert buf.relabel.episode_start.tolist() == [k * steps for k in range(buf.num_episodes)]
        EpisodicDataset(held.clone(), task=TASK)  # a valid EpisodicDataset layout

        batch = buf.sample()
        uid = batch["observation"][:, 0]
        t = batch["step"]
        goal = batch["desired_goal"]
        assert (batch["goal_source"] == 1).all()  # all "future" at ratio 1
        # goals come from the same (current) episode, at a next state t+1..T
        assert torch.equal(goal[:, 0], uid)
        assert (uid == torch.tensor([slot_owner[int(s)] for s in batch["episode"]])).all()
        assert ((goal[:, 1] >= t + 1) & (goal[:, 1] <= steps)).all()
        assert torch.equal(batch["goal_offset"], goal[:, 1].long() - t)
        assert torch.equal(batch["next", "desired_goal"], goal)
        assert torch.equal(
            batch["next", "reward"].squeeze(-1),
            task.reward_fn(batch["next", "achieved_goal"], goal),
        )
        # initial state: the first state of the transition's own episode, with the new goal
        assert torch.equal(batch["initial", "observation"][:, 0], uid)
        assert (batch["initial", "observation"][:, 1] == 0).all()
        assert torch.equal(batch["initial", "desired_goal"], goal)
    # the "future" goal range is covered (all offsets 1..T-t are drawn)
    assert set(batch["goal_offset"].tolist()) == set(range(1, steps + 1))


def test_buffer_rejects_incomplete_episodes():
    buf = EpisodeReplayBuffer(TASK, 50, episode_length=5)
    bad = _episodes([0], 5)
    bad["next", "done"][0, 2] = True
    with pytest.raises(ValueError, match="exactly episode_length"):
        buf.extend(bad)
    with pytest.raises(ValueError, match="rollout"):
        buf.extend(_episodes([0], 4))
    with pytest.raises(RuntimeError, match="empty"):
        buf.sample()


def test_normalizer_statistics_and_clip():
    norm = GoalNormalizer(2, 1, clip_range=5.0)
    x = torch.tensor([[1.0, 10.0], [3.0, 10.0]])
    norm.update(x, torch.tensor([[0.0], [1000.0]]))  # the goal is clipped to 200 first
    assert torch.allclose(norm.obs_mean, torch.tensor([2.0, 10.0]))
    assert torch.allclose(norm.obs_std, torch.tensor([1.0, 0.01]))  # eps floor
    assert torch.allclose(norm.goal_mean, torch.tensor([100.0]))
    td = norm(TensorDict({"observation": x, "desired_goal": torch.tensor([[0.0], [200.0]])}, [2]))
    assert torch.allclose(td["observation_norm"], torch.tensor([[-1.0, 0.0], [1.0, 0.0]]))
    assert torch.allclose(td["desired_goal_norm"], torch.tensor([[-1.0], [1.0]]))
    big = norm(TensorDict({"observation": x + 100, "desired_goal": x[:, :1]}, [2]))
    assert big["observation_norm"].abs().max() == 5.0


def _loss_batch(n: int = 64) -> TensorDict:
    g = torch.Generator().manual_seed(1)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    return TensorDict(
        {
            "observation_norm": r(n, OBS),
            "desired_goal_norm": r(n, GOAL),
            "action": r(n, ACT).clamp(-1, 1),
            "next": {
                "observation_norm": r(n, OBS),
                "desired_goal_norm": r(n, GOAL),
                "reward": -(torch.rand(n, 1, generator=g) > 0.5).float(),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


def _grads(module):
    return [p.grad for p in module.parameters()]


def test_ddpg_loss_wiring_and_target_clamp():
    torch.manual_seed(0)
    gamma = 0.98
    actor, critic = make_goal_actor_critic(OBS, GOAL, ACT, hidden=(32, 32))
    bounds = return_bounds(TASK, gamma)
    assert bounds == pytest.approx((-50.0, 0.0))
    loss = HERDDPGLoss(actor, critic, gamma=gamma, target_clamp=bounds)
    plain = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    plain.make_value_estimator(gamma=gamma)
    updater, _ = SoftUpdate(loss, tau=0.05), SoftUpdate(plain, tau=0.05)
    batch = _loss_batch()

    # the targets are DDPGLoss's own TD(0) targets, clamped; the rest is unchanged
    out, ref = loss(batch.clone()), plain(batch.clone())
    clamped = ref["target_value"].clamp(-50.0, 0.0)
    assert not torch.equal(clamped, ref["target_value"])  # the random critic overshoots 0
    assert torch.allclose(out["target_value"], clamped)
    assert torch.allclose(out["pred_value"], ref["pred_value"])
    assert torch.allclose(out["loss_value"], (ref["pred_value"] - clamped).pow(2).mean())
    assert torch.allclose(out["loss_actor"], ref["loss_actor"])

    # value loss -> critic only; actor loss and action penalty -> actor only
    for key, trained, frozen in (
        ("loss_value", critic, actor),
        ("loss_actor", actor, critic),
        ("loss_action_l2", actor, critic),
    ):
        actor.zero_grad(set_to_none=True)
        critic.zero_grad(set_to_none=True)
        loss(batch.clone())[key].backward()
        assert all(g is not None and g.abs().sum() > 0 for g in _grads(trained)), key
        assert all(g is None or g.abs().sum() == 0 for g in _grads(frozen)), key
        for params in (loss.target_actor_network_params, loss.target_value_network_params):
            assert all(p.grad is None for p in params.values(True, True))

    # the target clamp holds whatever the critic says
    last = critic.module.mlp[-1]
    with torch.no_grad():
        for params in (loss.target_value_network_params, plain.target_value_network_params):
            params.apply(lambda p: p.zero_())
        # target critic bias lives at module.mlp.<last>.bias
        for lo in (loss, plain):
            lo.target_value_network_params[
                "module", "mlp", str(len(critic.module.mlp) - 1), "bias"
            ].fill_(100.0)
    assert (loss(batch.clone())["target_value"] == 0).all()
    assert (plain(batch.clone())["target_value"] > 90).all()  # unclamped: r + 0.98 * 100
    with torch.no_grad():
        for lo in (loss, plain):
            lo.target_value_network_params[
                "module", "mlp", str(len(critic.module.mlp) - 1), "bias"
            ].fill_(-1000.0)
    assert (loss(batch.clone())["target_value"] == -50).all()
    assert (plain(batch.clone())["target_value"] < -900).all()
    assert last.bias.abs().max() < 10  # the online critic was not touched

    # SoftUpdate moves the targets by tau towards the online networks
    before = loss.target_value_network_params.clone()
    updater.step()
    online = loss.value_network_params
    expected = before.apply(lambda t, o: 0.95 * t + 0.05 * o, online)
    after = loss.target_value_network_params
    for key, value in expected.items(True, True):
        assert torch.allclose(after.get(key), value, atol=1e-6), key
    assert not torch.allclose(after.get(key), before.get(key))


def _random_td(n: int = 16) -> TensorDict:
    g = torch.Generator().manual_seed(2)
    return TensorDict(
        {
            "observation": torch.randn(n, OBS, generator=g),
            "desired_goal": torch.randn(n, GOAL, generator=g),
        },
        [n],
    )


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    norm = GoalNormalizer(OBS, GOAL)
    norm.update(torch.randn(100, OBS) * 3 + 1, torch.randn(100, GOAL) * 0.1)
    actor, critic = make_goal_actor_critic(OBS, GOAL, ACT, hidden=(16, 16))
    config = {
        "task": TASK,
        "obs_dim": OBS,
        "goal_dim": GOAL,
        "action_dim": ACT,
        "max_action": 1.0,
        "hidden": [16, 16],
        "clip_range": 5.0,
        "clip_obs": 200.0,
    }
    path = save_her_checkpoint(tmp_path / "x.pt", actor=actor, normalizer=norm, config=config)
    policy = load_her_policy(path)
    td = _random_td()
    expected = actor(norm(td.clone()))["action"]
    assert torch.equal(policy(td.clone())["action"], expected)
    assert set(policy(td.clone()).keys()) == {"observation", "desired_goal", "action"}
    # a picklable factory (for collect workers) gives the same policy
    factory = pickle.loads(pickle.dumps(HERPolicyFactory(path)))
    assert factory.factory and torch.equal(factory()(td.clone())["action"], expected)
    # exploration noise is off under DETERMINISTIC (evaluate) and on otherwise
    noisy = load_her_policy(path, noise=0.2, random_eps=0.3, seed=0)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(noisy(td.clone())["action"], expected)
    with set_exploration_type(ExplorationType.RANDOM):
        a = noisy(td.clone())["action"]
    assert not torch.equal(a, expected) and a.abs().max() <= 1
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        load_her_policy(tmp_path / "bad.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a"):
        load_her_policy(tmp_path / "other.pt")


def test_fetch_reach_end_to_end(tmp_path):
    """3000 env steps (1200 updates, 64x64 nets) reach >= 0.5 success; random actions get ~0.01-0.1.

    Measured on a busy 2-core machine (seeds 0, 1, 2): 1.0 / 0.9 / 1.0 at 3000
    steps (0.6-1.0 from 1500 steps on), about 25 s per run.
    """
    from torchrl_gofar.data import collect
    from torchrl_gofar.evaluation import evaluate

    ckpt = tmp_path / "FetchReach.pt"
    policy, history = train_ddpg_her(
        TASK,
        total_steps=3000,
        hidden=(64, 64),
        batch_size=128,
        updates_per_cycle=40,
        buffer_size=20_000,
        eval_every=None,
        eval_episodes=10,
        seed=0,
        checkpoint_path=ckpt,
        progress=False,
    )
    assert history["env_steps"] == [3000] and history["updates"] == [1200]
    assert history["success_rate"][-1] >= 0.5, history
    assert ckpt.exists() and (tmp_path / "FetchReach.best.pt").exists()
    loaded = load_her_policy(ckpt)
    td = _random_td()
    assert torch.equal(loaded(td.clone())["action"], policy(td.clone())["action"])
    res = evaluate(loaded, TASK, episodes=10, seed=history["config"]["eval_seed"])
    assert res.summary()["success_rate"] == pytest.approx(history["success_rate"][-1])
    ds = collect(TASK, HERPolicyFactory(ckpt), num_episodes=2, num_workers=0, progress=False)
    assert ds.num_transitions == 100


# --------------------------------------------------------------------------- the faster trainer


def _flags_only_at_last_step(td: TensorDict) -> bool:
    done = td["next", "done"].squeeze(-1)
    return bool(done[:, -1].all()) and not bool(done[:, :-1].any())


def test_gym_collector_gives_rollouts_of_the_torchrl_layout():
    from torchrl_gofar.envs import make_env
    from torchrl_gofar.online.collector import GymGoalCollector, TorchRLCollector, make_collector

    task = get_task(TASK)
    gen = torch.Generator().manual_seed(0)

    def act(obs, goal):  # a fixed random policy on tensors
        assert obs.shape == (3, OBS) and goal.shape == (3, GOAL)
        return torch.rand(3, ACT, generator=gen) * 2 - 1

    fast = make_collector(task, "auto", num_envs=3, seed=5, act=act, policy=None)
    assert isinstance(fast, GymGoalCollector)
    ref_env = make_env(TASK, num_envs=3, seed=5)
    ref = ref_env.rollout(task.max_steps, break_when_any_done=False)
    ref_env.close()
    episodes = [fast.rollout(), fast.rollout()]
    for got in episodes:
        assert got.batch_size == ref.batch_size == torch.Size([3, task.max_steps])
        stored = EpisodeReplayBuffer(TASK, 1000).data.keys(True, True)
        for key in stored:
            if key in ("episode", "step"):
                continue
            assert got.get(key).shape == ref.get(key).shape, key
            assert got.get(key).dtype == ref.get(key).dtype, key
        assert _flags_only_at_last_step(got) and not got["next", "terminated"].any()
        # the env's own reward and success are the task's functions of the next goals
        nxt = got["next"]
        assert torch.equal(
            nxt["reward"].squeeze(-1), task.reward_fn(nxt["achieved_goal"], nxt["desired_goal"])
        )
        assert torch.equal(
            nxt["is_success"].squeeze(-1),
            task.success_fn(nxt["achieved_goal"], nxt["desired_goal"]),
        )
        # time order: the next state of step t is the state of step t + 1
        assert torch.equal(got["next", "observation"][:, :-1], got["observation"][:, 1:])
        assert torch.equal(got["action"], got["action"].clamp(-1, 1))
    # three distinct envs, new goals each episode
    goals = torch.stack([e["desired_goal"][:, 0] for e in episodes])
    assert len({tuple(g.tolist()) for g in goals.reshape(-1, GOAL)}) == 6
    # the same seed and actions give the same episodes
    gen.manual_seed(0)
    again = make_collector(task, "gym", num_envs=3, seed=5, act=act, policy=None)
    assert (again.rollout() == episodes[0]).all()
    fast.close(), again.close()
    # the TorchRL collector: any task; a task without a gymnasium env refuses "gym"
    slow = make_collector(task, "torchrl", num_envs=2, seed=0, act=act, policy=_zero_policy())
    assert isinstance(slow, TorchRLCollector) and _flags_only_at_last_step(slow.rollout())
    slow.close()


def _zero_policy():
    from tensordict.nn import TensorDictModule

    class Zero(torch.nn.Module):
        def forward(self, obs):
            return torch.zeros(*obs.shape[:-1], ACT)

    return TensorDictModule(Zero(), ["observation"], ["action"])


def test_updates_are_the_eager_ddpg_her_steps_with_one_target_update_per_cycle():
    """HERLearner.update (UpdateStep) = the hand-written loop: sample, normalise, loss,
    backward, Adam, and the soft target update after every target_update_every-th update."""
    from torchrl_gofar.online.learner import make_learner

    task = get_task(TASK)

    def learner(seed=0):
        torch.manual_seed(seed)
        kw = dict(hidden=(16, 16), gamma=0.98, clip_target=True, action_l2=1.0, tau=0.05)
        return make_learner(
            task,
            **kw,
            lr=1e-3,
            actor_lr=None,
            max_action=1.0,
            device=torch.device("cpu"),
            target_update_every=3,
        )

    ours, ref = learner(), learner()
    gen = torch.Generator().manual_seed(3)
    buf = EpisodeReplayBuffer(TASK, 500, batch_size=32, generator=gen)
    buf.extend(_episodes([0, 1], 50))
    for lrn in (ours, ref):
        lrn.normalizer.update(buf.data["observation"][:100], buf.data["desired_goal"][:100])
    state = gen.get_state()
    out = ours.update(buf, 6, first=0)
    gen.set_state(state)
    batches = buf.sample(6 * 32)
    ref.normalizer(batches)
    ref.normalizer(batches["next"])
    for i in range(6):
        res = ref.loss(batches[i * 32 : (i + 1) * 32])
        total = res["loss_actor"] + res["loss_value"] + res["loss_action_l2"]
        ref.optimizer.zero_grad(set_to_none=True)
        total.backward()
        ref.optimizer.step()
        if (i + 1) % 3 == 0:
            ref.target_updater.step()
    assert torch.allclose(out["loss_value"], res["loss_value"], atol=1e-6)
    assert torch.allclose(out["q_mean"], res["pred_value"].mean(), atol=1e-6)
    for (key, a), b in zip(
        ours.loss.state_dict().items(), ref.loss.state_dict().values(), strict=True
    ):
        assert torch.allclose(a, b, atol=1e-6), key
    assert ours.update(buf, 0) is None


def test_resume_continues_the_run_exactly(tmp_path):
    """A run stopped half-way and resumed from its training state ends with the same
    weights, normaliser, optimiser and buffer as the run without the stop (the buffer
    wraps around on the way)."""
    kw = dict(
        total_steps=600,
        hidden=(16,),
        updates_per_cycle=5,
        buffer_size=350,
        eval_every=200,
        eval_episodes=2,
        seed=4,
        progress=False,
        state_every=200,
    )
    _, whole = train_ddpg_her(TASK, checkpoint_path=tmp_path / "a.pt", **kw)
    _, first = train_ddpg_her(TASK, checkpoint_path=tmp_path / "b.pt", **{**kw, "total_steps": 300})
    assert first["env_steps"][-1] == 300
    _, rest = train_ddpg_her(TASK, checkpoint_path=tmp_path / "b.pt", resume=True, **kw)
    a = torch.load(tmp_path / "a.state.pt", weights_only=True)
    b = torch.load(tmp_path / "b.state.pt", weights_only=True)
    assert a["counters"]["env_steps"] == b["counters"]["env_steps"] == 600
    for part in ("loss", "normalizer"):
        for key, value in a[part].items():
            assert torch.equal(value, b[part][key]), (part, key)
    for key, value in a["buffer"]["rows"].items():
        assert torch.equal(value, b["buffer"]["rows"][key]), key
    opt_a, opt_b = a["optimizer"]["state"], b["optimizer"]["state"]
    assert all(torch.equal(opt_a[i]["exp_avg_sq"], opt_b[i]["exp_avg_sq"]) for i in opt_a)
    # the resumed history continues the first call's (which evaluated at its end, 300)
    assert rest["env_steps"] == [200, 300, 400, 600] and whole["env_steps"] == [200, 400, 600]
    assert rest["success_rate"][-1] == whole["success_rate"][-1]
    assert rest["wall_s"] == sorted(rest["wall_s"])
    # the policy checkpoint is the version-1 file it always was
    assert torch.equal(
        load_her_policy(tmp_path / "a.pt")(_random_td())["action"],
        load_her_policy(tmp_path / "b.pt")(_random_td())["action"],
    )
    # a state of other settings is refused, naming them; resuming needs a checkpoint path
    with pytest.raises(ValueError, match="lr: saved 0.001, now 0.002"):
        train_ddpg_her(TASK, checkpoint_path=tmp_path / "b.pt", resume=True, **{**kw, "lr": 2e-3})
    with pytest.raises(ValueError, match="checkpoint_path"):
        train_ddpg_her(TASK, resume=True, total_steps=100)
    (tmp_path / "c.state.pt").write_bytes(b"not a state")
    with pytest.raises(ValueError, match="not a readable"):
        train_ddpg_her(TASK, checkpoint_path=tmp_path / "c.pt", resume=True, **kw)


def test_warm_start_loads_networks_and_normaliser_and_copies_targets(tmp_path):
    """init_from: the run starts from a checkpoint's actor, critic and normaliser, its
    targets equal to them (a fresh buffer and Adam), and records where it came from;
    a checkpoint of other networks is refused, naming the difference."""
    kw = dict(hidden=(16,), eval_episodes=0, progress=False, seed=3)
    train_ddpg_her(
        TASK, total_steps=100, updates_per_cycle=4, checkpoint_path=tmp_path / "a.pt", **kw
    )
    src = load_her_checkpoint(tmp_path / "a.pt")
    # no updates: what the warm-started run saves is what it loaded
    _, history = train_ddpg_her(
        TASK,
        total_steps=50,
        updates_per_cycle=0,
        checkpoint_path=tmp_path / "b.pt",
        state_every=50,
        init_from=tmp_path / "a.pt",
        **{**kw, "seed": 9},
    )
    assert history["config"]["init_from"] == {
        "path": str(tmp_path / "a.pt"),
        "env_steps": 100,
        "updates": 4,
    }
    dst = load_her_checkpoint(tmp_path / "b.pt")
    for part in ("actor", "critic"):
        for key, value in src[part].items():
            assert torch.equal(value, dst[part][key]), (part, key)
    # the normaliser went on counting the new episodes from the loaded statistics
    assert dst["normalizer"]["obs_count"] > src["normalizer"]["obs_count"]
    state = torch.load(tmp_path / "b.state.pt", weights_only=True)
    loss = state["loss"]
    targets = [k for k in loss if k.startswith("target_")]
    assert targets
    for key in targets:
        assert torch.equal(loss[key], loss[key.removeprefix("target_")]), key
    assert state["optimizer"]["state"] == {}  # Adam fresh
    with pytest.raises(ValueError, match=r"hidden: checkpoint \[16\], run \[8\]"):
        train_ddpg_her(TASK, total_steps=50, init_from=tmp_path / "a.pt", **{**kw, "hidden": (8,)})


@pytest.mark.slow
def test_compiled_bf16_trainer_runs_and_resumes(tmp_path):
    """compile=True, precision="bf16": the recipe's default path trains and resumes."""
    kw = dict(
        total_steps=200,
        hidden=(16,),
        updates_per_cycle=3,
        buffer_size=1000,
        eval_episodes=0,
        progress=False,
        compile=True,
        precision="bf16",
        state_every=100,
    )
    _, history = train_ddpg_her(TASK, checkpoint_path=tmp_path / "x.pt", **kw)
    assert history["updates"] == [6] and history["config"]["precision"] == "bf16"
    assert all(math.isfinite(v) for v in history["loss_value"])
    _, more = train_ddpg_her(
        TASK, checkpoint_path=tmp_path / "x.pt", resume=True, **{**kw, "total_steps": 300}
    )
    assert more["updates"] == [6, 9]


@pytest.mark.slow  # two recipe processes (imports and a FetchReach run each): 28 s
def test_recipe_trains_resumes_and_reports(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    recipe = Path(__file__).resolve().parents[1] / "recipes" / "train_her_expert.py"
    out = tmp_path / "r" / "FetchReach.pt"
    args = [sys.executable, str(recipe), "--task", TASK, "--out", str(out), "--steps", "200"]
    args += ["--hidden", "16", "--updates-per-cycle", "2", "--buffer-size", "1000"]
    args += ["--eval-every", "100", "--eval-episodes", "2", "--final-episodes", "2"]
    args += ["--no-compile", "--precision", "fp32", "--state-every", "100", "--no-progress"]
    done = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    again = subprocess.run(
        [*args[: args.index("200")], "300", *args[args.index("200") + 1 :], "--resume"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0, again.stderr
    records = [json.loads(x) for x in again.stdout.splitlines() if x.startswith("{")]
    assert records[0]["env_steps"] == 300 and records[0]["updates"] == 6
    assert out.with_name("FetchReach.state.pt").exists()
