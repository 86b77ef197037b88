import numpy as np
import pytest
import torch

from pipeline.gail.bc import new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.trainer import CHECKPOINT_NAME, train_gail


class _Killed(Exception):
    pass


def _cfg(**kw):
    return GailConfig.from_preset("ci", n_envs=32, samples_per_iteration=320, checkpoint_every=2, d_warmup_iterations=1,
                                  **kw)


def test_training_runs_and_records_metrics(expert, weather, route):
    cfg = _cfg()
    pol = new_policy(expert, False, cfg, seed=0)
    seen = []
    res = train_gail(expert, weather, route, pol, cfg, seed=3, on_progress=seen.append, n_iterations=3)
    assert [r["iteration"] for r in res.history] == [1, 2, 3] and len(seen) == 3
    for key in ("disc/acc_expert", "disc/acc_policy", "policy/kl", "policy/surrogate_gain",
                "episodes/mean_length", "episodes/reached_fraction", "time/samples_per_s"):
        assert key in res.history[-1]
    assert res.history[0]["policy/kl"] == 0.0  # D warm-up iteration: no policy step
    assert all(r["policy/kl"] <= cfg.max_kl * (1 + 1e-6) for r in res.history)
    assert res.samples_per_s > 0
    # the BC policy passed in is not modified
    for a, b in zip(pol.state_dict().values(), new_policy(expert, False, cfg, seed=0).state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_killed_training_resumes_from_checkpoint(tmp_path, expert, weather, route):
    cfg = _cfg()
    pol = new_policy(expert, True, cfg, seed=0)
    full = train_gail(expert, weather, route, pol, cfg, seed=5, n_iterations=5)

    def kill_at_3(row):
        if row["iteration"] == 3:
            raise _Killed

    with pytest.raises(_Killed):
        train_gail(expert, weather, route, pol, cfg, seed=5, n_iterations=5, checkpoint_dir=tmp_path,
                   on_progress=kill_at_3)
    assert (tmp_path / CHECKPOINT_NAME).is_file()
    resumed = train_gail(expert, weather, route, pol, cfg, seed=5, n_iterations=5, checkpoint_dir=tmp_path)
    assert resumed.resumed_from == 2  # last checkpoint before the kill
    assert [r["iteration"] for r in resumed.history] == [1, 2, 3, 4, 5]
    # exactly the uninterrupted run
    for a, b in zip(full.history, resumed.history, strict=True):
        for k in ("disc/loss", "policy/kl", "reward/mean", "episodes/finished"):
            assert a[k] == pytest.approx(b[k], rel=1e-5, abs=1e-7), k
    for (k, a), b in zip(full.policy.state_dict().items(), resumed.policy.state_dict().values(), strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-5, atol=1e-6, err_msg=k)
    # a different config does not reuse the checkpoint
    other = train_gail(expert, weather, route, pol, _cfg(d_lr=5e-4), seed=5, n_iterations=1, checkpoint_dir=tmp_path)
    assert other.resumed_from is None


def test_same_seed_and_threads_reproduce_the_policy_bit_for_bit(expert, weather, route):
    """Two runs with the same seed (and the fixture's thread count) give identical networks; another seed
    does not, so the test would notice randomness that ignores the seed as well as any that escapes it."""
    cfg = _cfg()
    pol = new_policy(expert, False, cfg, seed=0)
    runs = [train_gail(expert, weather, route, pol, cfg, seed=s, n_iterations=3) for s in (11, 11, 12)]
    for net in ("policy", "discriminator", "critic"):
        a, b, c = (getattr(r, net).state_dict() for r in runs)
        for k in a:
            assert torch.equal(a[k], b[k]), (net, k)
        assert any(not torch.equal(a[k], c[k]) for k in a), net
    for ra, rb in zip(runs[0].history, runs[1].history, strict=True):
        for k in ra:
            if not k.startswith("time/"):
                np.testing.assert_equal(ra[k], rb[k], err_msg=k)  # NaN equals NaN here


def test_progress_bar_is_drawn_from_the_callback_rows(expert, weather, route, capsys):
    """The library loop reports only through ``on_progress``; the command-line bar is a callback on top of it
    and still forwards every row to the caller's callback."""
    import inspect

    import pipeline.gail.trainer as trainer

    assert "tqdm" not in inspect.getsource(trainer)
    cfg = _cfg()
    seen = []
    train_gail(expert, weather, route, new_policy(expert, False, cfg, seed=0), cfg, seed=1, n_iterations=2,
               on_progress=seen.append, progress_bar=True)
    assert [r["iteration"] for r in seen] == [1, 2]
    assert "2/2" in capsys.readouterr().err
