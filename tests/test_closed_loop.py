"""The safety layer's data (issue 19): counterfactual flights from a snapshot, and the hybrid's own flights with
who flew, the nominal pilot's intended action and the counterfactual labels of the censored steps."""

from __future__ import annotations

import numpy as np
import pytest

from monoavoid.safety.data import load_collision_data
from monoavoid.sim.env import StreetCourseEnv
from monoavoid.sim.pilots import StraightPilot
from monoavoid.system.closed_loop import NOT_LABELLED, counterfactual_failure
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
    with pytest.raises(ValueError, match="need a hybrid"):
        CollectCollisionConfig(counterfactual=True)
