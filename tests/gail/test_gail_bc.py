import numpy as np
import torch

from pipeline.gail.bc import behaviour_clone, fit_bc, mse_n
from pipeline.gail.config import GailConfig
from pipeline.gail.networks import GaussianPolicy


def test_bc_recovers_a_known_linear_expert():
    g = torch.Generator().manual_seed(0)
    n, d = 4000, 10
    obs = torch.randn(n, d, generator=g) * torch.linspace(1, 50, d) + torch.linspace(-5, 5, d)
    w = torch.randn(d, 3, generator=g) * 0.1
    act = (obs - obs.mean(0)) / obs.std(0) @ w * torch.tensor([0.01, 0.02, 30.0]) + torch.tensor([-0.01, 0.0, -5.0])
    pol = GaussianPolicy(tuple(f"x{i}" for i in range(d)), (64, 64), generator=torch.Generator().manual_seed(1))
    pol.obs_norm.fit(obs)
    pol.act_norm.fit(act)
    before = float(mse_n(pol, obs, act).mean())
    fit_bc(pol, obs[:3000], act[:3000], epochs=60, lr=3e-3, batch_size=256, generator=g)
    after = float(mse_n(pol, obs[3000:], act[3000:]).mean())  # held-out
    assert after < 0.01 < before
    with torch.no_grad():
        pred = pol.act_norm.inverse(pol.mean_n(obs[3000:]))
    np.testing.assert_allclose(pred.numpy(), act[3000:].numpy(), atol=0.15 * float(act.std(0).max()))


def test_behaviour_clone_reports_cross_validation(expert):
    cfg = GailConfig.from_preset("ci", bc_epochs=8, bc_folds=3)
    pol, rep = behaviour_clone(expert, cfg, uses_metar=False, seed=0)
    assert len(rep.fold_val_mse_n) == 3 and np.isfinite(rep.val_mse_n)
    assert rep.val_mse_n < 1.0  # better than predicting the mean expert action
    assert rep.train_mse_n < rep.val_mse_n * 2
    assert rep.n_pairs == int(expert.offsets[-1]) - expert.n_flights
    assert len(rep.val_rmse_raw) == 3
    # Same seed, same policy.
    pol2, _ = behaviour_clone(expert, cfg, uses_metar=False, seed=0)
    for a, b in zip(pol.state_dict().values(), pol2.state_dict().values(), strict=True):
        assert torch.equal(a, b)
