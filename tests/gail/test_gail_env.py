import numpy as np
import pytest
import torch

from pipeline.gail.bc import new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.env import (
    LEFT_BOX,
    REACHED,
    RUNNING,
    TRUNCATED,
    TrajectoryEnv,
    outcome_after_step,
)
from pipeline.gail.expert import ExpertDataError, expert_from_enriched, obs_names
from pipeline.gail.policy_io import load_policy, save_policy
from pipeline.gail.rollout import StartBatch, rollout
from pipeline.geo import haversine_m
from pipeline.weather.cube import NOAA_FEATURES


def _env(expert, weather, route, n=64, max_points=50, metar=False, seed=0):
    return TrajectoryEnv(expert, weather, route, n, max_points, metar, torch.Generator().manual_seed(seed))


def test_starts_are_expert_points_with_cube_weather(expert, weather, route, cube):
    env = _env(expert, weather, route, n=200)
    s = env.state
    key = np.round(np.column_stack([expert.lon_deg, expert.lat_deg, expert.alt_m]), 9)
    pts = {tuple(r) for r in key}
    last = {tuple(key[i]) for i in expert.offsets[1:] - 1}
    got = np.round(np.column_stack([s.lon.numpy(), s.lat.numpy(), s.alt.numpy()]), 9)
    assert all(tuple(r) in pts and tuple(r) not in last for r in got)
    ref = cube.sample_matrix(s.lon.numpy(), s.lat.numpy(), s.alt.numpy(), s.time_s.numpy())
    np.testing.assert_allclose(s.obs[:, 4:10].numpy(), ref, rtol=1e-5)
    assert s.obs.shape[1] == len(obs_names(False))
    assert _env(expert, weather, route, metar=True).state.obs.shape[1] == len(obs_names(True))


def test_step_applies_action_and_looks_weather_up_again(expert, weather, route, cube):
    env = _env(expert, weather, route, n=32, max_points=1000)
    s0 = env.state
    act = torch.tensor([[0.001, -0.002, -10.0]]).repeat(32, 1)
    res = env.step(act)
    alive = (res.outcome == RUNNING).numpy()
    assert alive.all()
    np.testing.assert_allclose(env.state.lon.numpy(), s0.lon.numpy() + 0.001, atol=1e-7)
    np.testing.assert_allclose(env.state.alt.numpy(), s0.alt.numpy() - 10.0, atol=1e-4)
    np.testing.assert_allclose(env.state.time_s.numpy(), s0.time_s.numpy() + route.dt_s)
    ref = cube.sample_matrix(env.state.lon.numpy(), env.state.lat.numpy(), env.state.alt.numpy(), env.state.time_s.numpy())
    np.testing.assert_allclose(env.state.obs[:, 4:10].numpy(), ref, rtol=1e-5)


def test_all_termination_rules_fire(route):
    d = route.destination
    lon = torch.tensor([d.lon_deg + 0.01, route.bbox.lon_max + 0.01, 0.0, 0.0, d.lon_deg, route.bbox.lon_min - 1.0],
                       dtype=torch.float64)
    lat = torch.tensor([d.lat_deg, 40.5, 40.5, 40.5, d.lat_deg, 40.5], dtype=torch.float64)
    n_points = torch.tensor([5, 5, 5, 50, 50, 50])
    out = outcome_after_step(route, lon, lat, n_points, max_points=50)
    # reached (≈0.85 km away), left box, running, truncated, reached beats truncated, left box beats truncated
    assert out.tolist() == [REACHED, LEFT_BOX, RUNNING, TRUNCATED, REACHED, LEFT_BOX]
    assert float(haversine_m(lon[:1], lat[:1], torch.tensor([d.lon_deg]), torch.tensor([d.lat_deg])))\
        == pytest.approx(0.01 * np.pi / 180 * 6_371_008.8 * np.cos(np.deg2rad(d.lat_deg)), rel=1e-3)


def test_finished_episodes_are_replaced_in_place(expert, weather, route):
    env = _env(expert, weather, route, n=16, max_points=3)
    zero = torch.zeros(16, 3)
    env.step(zero)
    assert (env.state.n_points == 2).all()
    res = env.step(zero)  # third point: every episode is truncated and restarted
    assert (res.outcome == TRUNCATED).all()
    assert (env.state.n_points == 1).all()
    assert torch.all(res.final_progress == 1.0)
    # leaving the box: a huge eastward step
    res = env.step(torch.tensor([[5.0, 0.0, 0.0]]).repeat(16, 1))
    assert (res.outcome == LEFT_BOX).all()
    assert bool(route.bbox.contains(env.state.lon, env.state.lat).all())


def test_bad_expert_rows_name_the_flight(flights_df):
    df = flights_df.copy()
    bad = df.index[df.flight_id == "toy0003"][5]
    df.loc[bad, "step"] = 999
    with pytest.raises(ExpertDataError, match="toy0003"):
        expert_from_enriched(df)
    df = flights_df.copy()
    df.loc[df.index[df.flight_id == "toy0002"][3], NOAA_FEATURES[0]] = np.nan
    with pytest.raises(ExpertDataError, match="toy0002.*non-finite"):
        expert_from_enriched(df)
    with pytest.raises(ExpertDataError, match="missing column"):
        expert_from_enriched(flights_df.drop(columns=["u_mps"]))


@pytest.mark.parametrize("uses_metar", [False, True])
def test_rollout_layout_and_policy_io_roundtrip(tmp_path, expert, weather, route, uses_metar):
    cfg = GailConfig.from_preset("ci")
    pol = new_policy(expert, uses_metar, cfg, seed=0)
    save_policy(pol, tmp_path / "p", meta={"route": route.name})
    loaded = load_policy(tmp_path / "p")
    assert loaded.uses_metar is uses_metar and loaded.meta == {"route": route.name}
    o = expert.offsets[:-1][:3]
    start = StartBatch(expert.lon_deg[o], expert.lat_deg[o], expert.alt_m[o], expert.time_s[o], expert.elapsed_s[o],
                       expert.metar[:3] if uses_metar else None)
    res = [rollout(p, weather, route, start, 4, torch.Generator().manual_seed(5), max_steps=60) for p in (pol, loaded)]
    np.testing.assert_array_equal(res[0].positions, res[1].positions)
    r = res[0]
    assert r.positions.shape[0] == 12 and r.positions.shape[2] == 3 and r.positions.shape[1] <= 60
    assert (r.lengths >= 2).all() and (r.lengths <= 60).all()
    for i in range(12):
        assert np.isfinite(r.positions[i, : r.lengths[i]]).all()
        assert np.isnan(r.positions[i, r.lengths[i]:]).all()
        np.testing.assert_allclose(r.positions[i, 0], [expert.lon_deg[o[i // 4]], expert.lat_deg[o[i // 4]],
                                                       expert.alt_m[o[i // 4]]])
    assert set(np.unique(r.outcome)) <= {REACHED, LEFT_BOX, TRUNCATED}
    assert ((r.outcome == TRUNCATED) == (r.lengths == 60)).all() or (r.outcome != TRUNCATED).any()
    # runs of one start differ (stochastic); deterministic runs coincide
    assert not np.allclose(r.positions[0, 1], r.positions[1, 1])
    det = rollout(pol, weather, route, start, 2, torch.Generator(), max_steps=20, deterministic=True)
    np.testing.assert_allclose(det.positions[0], det.positions[1], rtol=1e-9)  # float32 GEMM row order
    if uses_metar:
        with pytest.raises(ValueError, match="METAR"):
            rollout(pol, weather, route, StartBatch(*(a for a in (start.lon_deg, start.lat_deg, start.alt_m,
                                                                    start.time_s, start.elapsed_s))), 1, torch.Generator())


def test_a_padded_box_moves_only_the_box_exit_rule(route):
    lon = torch.tensor([0.0, 0.0, 0.0], dtype=torch.float64)
    lat = torch.tensor([route.bbox.lat_max + 0.1, route.bbox.lat_max + 0.3, 40.5], dtype=torch.float64)
    n_points = torch.tensor([5, 5, 50])
    assert outcome_after_step(route, lon, lat, n_points, 50).tolist() == [LEFT_BOX, LEFT_BOX, TRUNCATED]
    padded = route.bbox.padded(0.25)
    assert outcome_after_step(route, lon, lat, n_points, 50, padded).tolist() == [RUNNING, LEFT_BOX, TRUNCATED]


def test_training_env_ends_episodes_at_the_region_it_is_given(expert, weather, route):
    """The training env takes the padded region (GailConfig.box_margin_deg): a step to 0.1° north of the
    paper's box edge goes on there and ends the episode with the plain box."""
    outcomes = {}
    for name, box in (("plain", None), ("padded", route.bbox.padded(GailConfig().box_margin_deg))):
        env = TrajectoryEnv(expert, weather, route, 8, 1000, False, torch.Generator().manual_seed(3), box=box)
        s = env.state
        act = torch.stack([torch.zeros(8, dtype=torch.float64), route.bbox.lat_max + 0.1 - s.lat,
                           torch.zeros(8, dtype=torch.float64)], dim=1)
        outcomes[name] = env.step(act).outcome
    assert (outcomes["plain"] == LEFT_BOX).all()
    assert (outcomes["padded"] == RUNNING).all()


def test_region_margin_is_validated():
    assert GailConfig().box_margin_deg == 0.25
    assert GailConfig.from_preset("paper", box_margin_deg=0.0).box_margin_deg == 0.0
    with pytest.raises(ValueError, match="box_margin_deg"):
        GailConfig(box_margin_deg=-0.1)


def test_dropping_finished_runs_from_the_batch_changes_no_run(expert, weather, route):
    """Runs that end early leave the batch (``compact_below``) but every run keeps its own noise draws, so
    its points and outcome are those of the rollout that steps every row to the end."""
    pol = new_policy(expert, False, GailConfig.from_preset("ci"), seed=0)
    rng = np.random.default_rng(4)
    idx = np.concatenate([expert.offsets[1:] - k for k in (3, 10, 40)] + [expert.offsets[:-1][:4]])  # near the end, and first points
    idx = rng.permutation(idx)
    start = StartBatch(expert.lon_deg[idx], expert.lat_deg[idx], expert.alt_m[idx], expert.time_s[idx],
                       expert.elapsed_s[idx])
    res = {c: rollout(pol, weather, route, start, 3, torch.Generator().manual_seed(9), max_steps=150, compact_below=c)
           for c in (0.0, 0.75, 1.0)}
    lengths = res[0.0].lengths
    assert lengths.min() < 0.5 * lengths.max()  # the batch really shrinks as runs end
    for c in (0.75, 1.0):
        np.testing.assert_array_equal(res[c].lengths, lengths)
        np.testing.assert_array_equal(res[c].outcome, res[0.0].outcome)
        np.testing.assert_allclose(res[c].positions, res[0.0].positions, rtol=0, atol=1e-7, equal_nan=True)
    with pytest.raises(ValueError, match="compact_below"):
        rollout(pol, weather, route, start, 1, torch.Generator(), compact_below=1.5)


def _stepwise_noise(res, pol):
    """The normalised noise each run was drawn with, read back from its steps (a policy whose mean is 0)."""
    steps = np.diff(res.positions, axis=1)  # [runs, T, 3] raw actions
    return (steps - pol.act_norm.mean.numpy()) / pol.act_norm.std.numpy() / float(torch.exp(pol.log_std))


def test_correlated_noise_keeps_the_marginal_and_correlates_consecutive_steps(expert, weather, route):
    pol = new_policy(expert, False, GailConfig.from_preset("ci"), seed=0)
    with torch.no_grad():  # mean action 0 (normalised): every step is the noise itself
        for p in pol.net.parameters():
            p.zero_()
        pol.log_std.fill_(-3.0)  # small steps: no run leaves the box or arrives in 40 steps
    o = expert.offsets[:-1][:1]
    start = StartBatch(expert.lon_deg[o], expert.lat_deg[o], expert.alt_m[o], expert.time_s[o], expert.elapsed_s[o])
    kw = dict(max_steps=40, compact_below=0.0)
    iid = rollout(pol, weather, route, start, 400, torch.Generator().manual_seed(3), **kw)
    same = rollout(pol, weather, route, start, 400, torch.Generator().manual_seed(3), noise_correlation=0.0, **kw)
    np.testing.assert_array_equal(iid.positions, same.positions)  # ρ = 0 is the paper's draws exactly
    ar = rollout(pol, weather, route, start, 400, torch.Generator().manual_seed(3), noise_correlation=0.8, **kw)
    assert (ar.lengths == 40).all() and (iid.lengths == 40).all()
    for res, rho in ((iid, 0.0), (ar, 0.8)):
        e = _stepwise_noise(res, pol)[:, :, 1]
        assert e.std() == pytest.approx(1.0, rel=0.05)
        lag1 = np.corrcoef(e[:, 1:].ravel(), e[:, :-1].ravel())[0, 1]
        assert lag1 == pytest.approx(rho, abs=0.05)
    with pytest.raises(ValueError, match="noise_correlation"):
        rollout(pol, weather, route, start, 1, torch.Generator(), noise_correlation=1.0)


def test_the_floor_holds_near_the_destination_only(expert, weather, route):
    pol = new_policy(expert, False, GailConfig.from_preset("ci"), seed=0)
    with torch.no_grad():  # every step descends 200 m straight toward the destination
        for p in pol.net.parameters():
            p.zero_()
    dest = route.destination
    lon = np.array([dest.lon_deg + 0.1, dest.lon_deg + 1.0])  # ~8 km and ~85 km east of it
    start = StartBatch(lon, np.full(2, dest.lat_deg), np.full(2, 1500.0), np.full(2, expert.time_s[0]), np.zeros(2))
    with torch.no_grad():
        pol.act_norm.mean.copy_(torch.tensor([0.0, 0.0, -200.0]))
    res = rollout(pol, weather, route, start, 1, torch.Generator(), max_steps=30, deterministic=True,
                  floor_m=np.array([dest.elevation_m + 100.0] * 2))
    near, far = res.positions[0, : res.lengths[0]], res.positions[1, : res.lengths[1]]
    assert near[:, 2].min() == pytest.approx(dest.elevation_m + 100.0)  # held at the floor, never below
    assert far[:, 2].min() < dest.elevation_m  # 85 km out nothing holds it (the paper's environment)
