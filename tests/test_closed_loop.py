"""The safety layer's data (issue 19): counterfactual flights from a snapshot, and the hybrid's own flights with
who flew, the nominal pilot's intended action and the counterfactual labels of the censored steps."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from monoavoid.safety.data import CF_SKIPPED, load_collision_data
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.sim.pilots import StraightPilot
from monoavoid.system.closed_loop import NOT_LABELLED, SKIPPED, counterfactual_failure
from monoavoid.system.collect_collision import CollectCollisionConfig, collect_collision

AHEAD = [0.0, 3.5, -3.5, 3.5, -3.5, 3.5]  # the first car (x = 20 m) straight ahead, the others aside


@pytest.mark.slow
def test_a_counterfactual_flight_tells_the_failure_within_the_horizon_and_undoes_itself():
    env = StreetCourseEnv()
    pilot = StraightPilot()
    try:
        obs, _ = env.reset(seed=0, options={"car_lateral_m": AHEAD})
        verdicts = []
        crash_step = None
        for step in range(80):
            action = pilot.act(obs)
            before = env.data.qpos.copy()
            verdicts.append(counterfactual_failure(env, pilot, action, horizon=10))
            assert np.array_equal(env.data.qpos, before) and env.steps == step  # undone
            obs, _, terminated, _, info = env.step(action)
            if terminated:
                crash_step = step
                break
        assert info["outcome"] == "collision" and crash_step is not None
        failed = [f for f, _ in verdicts]
        # The real flight crashed at crash_step: a branch from step s (the same straight flight) fails within 10
        # steps exactly when s is one of the last 10 steps.
        assert failed == [s > crash_step - 10 for s in range(crash_step + 1)]
        assert all(cost == 10 for f, cost in verdicts if not f)
    finally:
        env.close()


@pytest.mark.slow
def test_the_hybrids_own_flights_label_the_censored_steps(tmp_path):
    config = CollectCollisionConfig(hybrid="expert-only", depth="true", episodes=2, seed=20, workers=1,
                                    out_dir=str(tmp_path / "safety"), counterfactual=True, episodes_per_shard=1)
    assert config.pilot == "straight"  # the hybrid's nominal pilot
    collect_collision(config)
    shards = sorted((tmp_path / "safety").glob("shard_*.npz"))
    took_over = labelled = 0
    for path in shards:
        with np.load(path) as shard:
            controller, cf, episode = shard["controller"], shard["cf"], shard["episode"]
            assert shard["cf_env_steps"].sum() > 0
            for seed in np.unique(episode):
                c, f = controller[episode == seed], cf[episode == seed]
                censored = c.astype(bool).copy()
                for start in np.flatnonzero(np.diff(np.r_[0, c]) == 1):  # each hand-over
                    censored[max(start - 9, 0):start] = True
                assert np.array_equal(f != NOT_LABELLED, censored)  # exactly the censored steps
                took_over += int(c.sum())
                labelled += int((f != NOT_LABELLED).sum())
    assert took_over > 0 and labelled > took_over
    observed = load_collision_data(tmp_path / "safety", labels="failure")
    counterfactual = load_collision_data(tmp_path / "safety", labels="failure", counterfactual=True)
    assert observed.labels.shape == counterfactual.labels.shape
    assert np.all(observed.track_half_width == 5.0)  # kept per step, for a predictor reading the track's edges
    with pytest.raises(ValueError, match="need a hybrid"):
        CollectCollisionConfig(counterfactual=True)


def _censored_steps(controller: np.ndarray) -> np.ndarray:
    """The steps whose real outcome a hand-over hides: contingency-flown, or within 9 steps before a hand-over."""
    censored = controller.astype(bool).copy()
    for start in np.flatnonzero(np.diff(np.r_[0, controller]) == 1):
        censored[max(start - 9, 0):start] = True
    return censored


@pytest.mark.slow
@pytest.mark.parametrize("course", ["mix", "moving", "noisy-odometry"])
def test_the_steps_before_a_hand_over_share_its_flight_and_get_the_labels_of_their_own(course):
    """The nominal pilot's flight from a step before a hand-over is the real flight to the hand-over and then the
    hand-over's counterfactual: labelled from that one flight, the labels are those of a flight of their own (the
    env, its movers and its odometry noise replay exactly), at a fraction of the env steps."""
    from monoavoid.sim.wrappers import depth_key
    from monoavoid.system.closed_loop import fly_hybrid_and_record
    from monoavoid.system.systems import SystemConfig, make_system

    env, pilot = make_system(SystemConfig(system="expert-only", depth="true", course=course))
    try:
        handovers = 0
        for seed in (20, 21):
            shared = fly_hybrid_and_record(env, pilot, seed, depth_key("true"))
            own = fly_hybrid_and_record(env, pilot, seed, depth_key("true"), share_handover_flight=False)
            assert np.array_equal(shared["features"], own["features"])
            assert np.array_equal(shared["cf"], own["cf"])
            assert np.array_equal(shared["cf"] != NOT_LABELLED, _censored_steps(shared["controller"]))
            before_handover = _censored_steps(shared["controller"]) & ~shared["controller"].astype(bool)
            # each flight of its own costs at least one env step, and the shared ones cost none
            assert own["cf_env_steps"][0] - shared["cf_env_steps"][0] >= before_handover.sum() > 0
            handovers += int((np.diff(np.r_[0, shared["controller"]]) == 1).sum())
        assert handovers > 0
    finally:
        env.close()


@pytest.mark.slow
def test_labelling_every_third_contingency_step_flies_fewer_and_agrees_with_the_full_labels(tmp_path):
    def collect(folder: str, label_every: int) -> list[dict]:
        collect_collision(CollectCollisionConfig(
            hybrid="expert-only", depth="true", episodes=2, seed=20, workers=1, out_dir=str(tmp_path / folder),
            counterfactual=True, episodes_per_shard=1, label_every=label_every))
        shards = []
        for path in sorted((tmp_path / folder).glob("shard_*.npz")):
            with np.load(path) as shard:
                shards.append({k: shard[k] for k in shard})
        return shards

    full, third = collect("full", 1), collect("third", 3)
    for a, b in zip(full, third, strict=True):
        assert np.array_equal(a["features"], b["features"])  # the counterfactuals leave the real flight alone
        controller = a["controller"]
        activation = a["activation"]
        since_handover = np.zeros(len(controller), int)  # contingency steps since the activation's first
        for i in range(1, len(controller)):
            same_activation = controller[i - 1] and activation[i] == activation[i - 1]
            since_handover[i] = since_handover[i - 1] + 1 if controller[i] and same_activation else 0
        chosen = _censored_steps(controller) & ~(controller.astype(bool) & (since_handover % 3 != 0))
        assert np.array_equal(b["cf"] >= 0, chosen)  # before hand-overs: all; in an activation: its 1st, 4th, ...
        assert np.array_equal(b["cf"][chosen], a["cf"][chosen])  # the same flights, the same verdicts
        assert np.array_equal(b["cf"] == SKIPPED, _censored_steps(controller) & ~chosen)
        assert 0 < b["cf_env_steps"].sum() < 0.6 * a["cf_env_steps"].sum()
    data = load_collision_data(tmp_path / "third", labels="failure", counterfactual=True)
    assert np.array_equal(~data.known, np.concatenate([s["cf"] for s in third]) == SKIPPED)
    with pytest.raises(ValueError, match="needs counterfactual"):
        CollectCollisionConfig(hybrid="expert-only", label_every=3)


class _Lanes:
    """A stand-in for StreetCourseEnv without MuJoCo (fast): the drone's lane 0..10 moves by the action's lateral
    command plus seeded noise, obstacles sit in seeded (step, lane) cells; it ends in a collision, out of bounds,
    completion or a nominal-step timeout; `snapshot`/`restore` hold everything, the noise generator included."""

    length = 120

    def __init__(self) -> None:
        self.unwrapped = self

    def reset(self, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        self.obstacles = self.rng.random((self.length + 1, 11)) < 0.08
        self.y, self.steps, self.nominal_steps, self.contingency_active = 5, 0, 0, False
        return self._obs(), {"x_m": 0.0, "y_m": 5.0}

    def _obs(self):
        depth = np.zeros((9, 16), np.float32)
        depth[0, :2] = self.y, self.steps
        return {"depth": depth, "kinematics": np.zeros(16, np.float32)}

    def snapshot(self):
        return self.y, self.steps, self.nominal_steps, self.contingency_active, copy.deepcopy(self.rng.bit_generator.state)

    def restore(self, snapshot):
        self.y, self.steps, self.nominal_steps, self.contingency_active, state = snapshot
        self.rng.bit_generator.state = copy.deepcopy(state)

    def set_contingency_active(self, active):
        self.contingency_active = bool(active)

    def step(self, action):
        noise = int(self.rng.random() < 0.2) * int(self.rng.choice([-1, 1]))
        self.y += round(float(action[1])) + noise
        self.steps += 1
        self.nominal_steps += not self.contingency_active
        outcome = None
        if not 0 <= self.y <= 10:
            outcome = "out_of_bounds"
        elif self.obstacles[self.steps, self.y]:
            outcome = "collision"
        elif self.steps >= self.length:
            outcome = "completed"
        elif self.nominal_steps >= self.length - 20:
            outcome = "timeout"
        info = {"outcome": outcome, "steps": self.steps, "nominal_steps": self.nominal_steps,
                "x_m": float(self.steps), "y_m": float(self.y)}
        return self._obs(), 0.0, outcome in ("collision", "out_of_bounds", "completed"), outcome == "timeout", info


class _Weaver:
    """The nominal pilot: weaves a lane a step, turning every 7 steps (stateless)."""

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return np.array([0.3, 1.0 if int(obs["depth"][0, 1]) // 7 % 2 == 0 else -1.0, 0.0], np.float32)


class _ScheduledHybrid:
    """Hands over on a seeded schedule of activations, some beginning the step after the last one ended."""

    def __init__(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.starts, self.active = set(), np.zeros(400, bool)
        t = 0
        while t < 400:
            t += 0 if rng.random() < 0.3 else int(rng.integers(1, 25))  # 0: straight after the last one
            self.starts.add(t)
            length = int(rng.integers(1, 15))
            self.active[t:t + length] = True
            t += length
        self.nominal, self.controller, self.activations = _Weaver(), "nominal", 0

    def reset(self, seed=None):
        self.activations = 0

    def act(self, obs):
        y, t = int(obs["depth"][0, 0]), int(obs["depth"][0, 1])
        if not self.active[t]:
            self.controller = "nominal"
            return self.nominal.act(obs)
        self.activations += t in self.starts
        self.controller = "contingency"
        return np.array([0.3, float(np.sign(5 - y)), 0.0], np.float32)


def test_shared_hand_over_flights_give_each_step_the_label_of_its_own_flight_on_a_stand_in_course():
    """Fast and exhaustive where the MuJoCo tests are slow and few: 150 seeded courses and hand-over schedules,
    every censored step labelled both ways, including the boundary `steps == horizon - (h - t)`."""
    from monoavoid.system.closed_loop import fly_hybrid_and_record

    env = _Lanes()
    before_handover = []
    for seed in range(150):
        hybrid = _ScheduledHybrid(seed + 1000)
        full = fly_hybrid_and_record(env, hybrid, seed, "depth")
        own = fly_hybrid_and_record(env, hybrid, seed, "depth", share_handover_flight=False)
        assert np.array_equal(full["features"], own["features"]) and np.array_equal(full["cf"], own["cf"])
        assert own["cf_env_steps"][0] >= full["cf_env_steps"][0]
        controller = full["controller"].astype(bool)
        before_handover.append(full["cf"][(full["cf"] >= 0) & ~controller])
        thinned = fly_hybrid_and_record(env, hybrid, seed, "depth", label_every=3)
        labelled = thinned["cf"] >= 0
        assert np.array_equal(thinned["cf"][labelled], full["cf"][labelled])  # a subset of the same labels
        assert np.array_equal(labelled | (thinned["cf"] == SKIPPED), full["cf"] >= 0)
        steps = np.arange(len(controller))
        begins = controller & np.isin(steps, sorted(hybrid.starts))  # every activation's first step
        assert labelled[begins].all()  # is flown, also one that begins straight after the last ended
    labels = np.concatenate(before_handover)
    assert (labels == 1).sum() > 20 and (labels == 0).sum() > 20  # both verdicts, many times


def test_frames_of_unknown_label_are_kept_for_history_but_never_trained_or_scored(tmp_path):
    """Censored steps left unlabelled carry the signal with the wrong observed label (completed episodes): trained
    on, they would blur it; the loader marks them unknown, training and scoring leave them out."""
    from monoavoid.safety.evaluation import evaluate_collision, load_net
    from monoavoid.safety.training import TrainCollisionConfig, train_collision

    rng = np.random.default_rng(0)
    folder = tmp_path / "data"
    folder.mkdir()
    parts = []
    for e in range(40):
        n = 30
        features = rng.normal(0, 0.1, (n, 160)).astype(np.float32)
        cf = np.full(n, NOT_LABELLED, np.int8)
        collided = np.zeros(n, bool)
        if e % 2 == 0:  # a crash: the last 10 steps show the car
            collided[-1] = True
            features[-10:, 0] += 1.5
        else:  # the contingency flew steps 10-19, showing the car; never labelled
            features[10:20, 0] += 1.5
            cf[10:20] = CF_SKIPPED
        parts.append({"features": features, "actions": np.ones(n, np.int8), "collided": collided,
                      "episode": np.full(n, 100 + e, np.int64), "step": np.arange(n, dtype=np.int32), "cf": cf,
                      "outcome": np.array(["collision" if e % 2 == 0 else "completed"])})
    for i in range(0, 40, 10):
        chunk = parts[i:i + 10]
        np.savez(folder / f"shard_{i // 10:05d}.npz", **{k: np.concatenate([c[k] for c in chunk]) for k in chunk[0]})
    data = load_collision_data(folder, labels="failure", counterfactual=True)
    assert len(data.known) == 40 * 30 and int((~data.known).sum()) == 20 * 10
    summary = train_collision(TrainCollisionConfig(data=(str(folder),), out_dir=str(tmp_path / "run"), batches=300,
                                                   eval_every=300, labels="failure", counterfactual=True))
    assert summary["data"]["unlabelled_frames"] == 200 and summary["data"]["frames"] == 1000
    figures, p = evaluate_collision(load_net(tmp_path / "run" / "best.safetensors"), data, batches=200)
    assert len(p) == 1200 and figures["data"]["frames"] == 1000
    assert figures["natural"]["auroc"] > 0.99  # scored on known frames only: the signal is clean there
    # Trained on known frames only: the car means a crash (trained on the unknown ones too, about 0.6).
    assert p[data.known & data.labels].mean() > 0.9
    observed = load_collision_data(folder, labels="failure")  # observed labels: every frame known
    assert observed.known.all()
    # The unknown frames stay as the earlier frames of the known ones after them: a 2-frame predictor's input at
    # step 25 of a completed episode holds step 15's (unlabelled) frame, and it trains on the known frames.
    from monoavoid.features import stacked_features

    first_completed = np.flatnonzero(data.episode == 101)
    stacked = stacked_features(data.features, data.step, (10,))
    assert np.array_equal(stacked[first_completed[25], 160:], data.features[first_completed[15]])
    assert not data.known[first_completed[15]] and data.known[first_completed[25]]
    two_frames = train_collision(TrainCollisionConfig(data=(str(folder),), out_dir=str(tmp_path / "run2"), batches=100,
                                                      eval_every=100, labels="failure", counterfactual=True,
                                                      history=(10,)))
    assert two_frames["data"]["unlabelled_frames"] == 200


def test_a_hybrid_with_a_shield_is_refused_as_a_data_collector():
    """A shield step flies another action than the pilot's with no hand-over: its label is not the pilot's."""
    from monoavoid.system.closed_loop import fly_hybrid_and_record

    class Shielded:
        shield = "first"

    with pytest.raises(ValueError, match="shield off"):
        fly_hybrid_and_record(None, Shielded(), seed=0, key="depth")


class _ActionOfTheFrameTwoBack(torch.nn.Module):
    """A stand-in RainbowNet for a pilot with history (2,): all probability on the top return for paper action
    (step of the frame two steps back) % 4, read off the stand-in course's depth cell that holds the step."""

    def __init__(self, atoms: int) -> None:
        super().__init__()
        self.atoms = atoms

    def forward(self, x):
        step = torch.round((x[:, 160 + 1] + 1) * 15).long()  # feature_vector: depth 0..30 m -> -1..1
        probs = torch.zeros(len(x), 4, self.atoms)
        probs[:, :, 0] = 1.0
        probs[torch.arange(len(x)), step % 4] = torch.nn.functional.one_hot(torch.tensor(self.atoms - 1),
                                                                          self.atoms).float()
        return probs


def test_a_pilot_with_earlier_frames_sees_each_frame_once_in_the_hybrids_recorded_flights(tmp_path):
    """The intended action recorded at every step, contingency-flown ones included, is the pilot's on the
    episode's own frames, each seen once: asking the pilot again at a contingency step (what the record did for
    stateless pilots) would add that frame a second time and shift its history by a step."""
    from dataclasses import asdict

    from monoavoid.policy.network import RainbowNet
    from monoavoid.policy.pilot import RLPilot
    from monoavoid.policy.training import TrainPolicyConfig
    from monoavoid.system.closed_loop import fly_hybrid_and_record
    from monoavoid.system.hybrid import HybridPilot
    from monoavoid.weights_io import save_tensors
    from tests.synthetic import StepsContingency

    save_tensors(tmp_path / "h.safetensors", RainbowNet(160 * 2).state_dict(),
                 {"config": asdict(TrainPolicyConfig(history=(2,)))})
    pilot = RLPilot(tmp_path / "h.safetensors")
    pilot.net = _ActionOfTheFrameTwoBack(len(pilot.support))

    class Scheduled:  # alarms at steps 3, 9 and 16 (the step is in the frame)
        def probability(self, obs, action):
            return 0.9 if int(obs["depth"][0, 1]) in (3, 9, 16) else 0.1

    back_to_the_middle = StepsContingency(2, lambda obs: np.array([0.3, float(np.sign(5 - int(obs["depth"][0, 0]))),
                                                                   0.0], np.float32))
    hybrid = HybridPilot(pilot, Scheduled(), back_to_the_middle)
    env = _Lanes()
    # the first stand-in course the episode lasts 25 steps on (the frame holds the step up to 30)
    seed = next(s for s in range(200) if len(fly_hybrid_and_record(env, hybrid, s, "depth", counterfactual=False)
                                             ["step"]) >= 25)
    for share in (True, False):
        record = fly_hybrid_and_record(env, hybrid, seed, "depth", horizon=4, share_handover_flight=share)
        steps = record["step"][:25]
        assert record["controller"][:25].sum() == 6  # three activations of two steps, with counterfactual flights
        assert np.array_equal(record["actions"][:25], np.maximum(steps - 2, 0) % 4)
