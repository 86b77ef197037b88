"""Time to a good model, on one cluster of a lake whose ingest and clustering are done (two consecutive months:
``python -m pipeline.synth --months 2`` then ``python -m assets.run_pipeline --stages ingest,clustering``).

A. **Stopping rule against the fixed budget**, on the first month's flights: the preset's BC + GAIL with
   ``stopping="fixed"`` (BC with its k-fold CV and every GAIL iteration, the last policy kept) and with
   ``stopping="held_out"`` (scored on the calibration flights, stopped by the rule, the best policy kept; BC's
   epochs capped at ``bc_max_pairs_per_epoch`` pairs).
B. **Warm-started retraining against one from scratch**, when the second month lands: all on the two months'
   flights with the held-out rule, one from scratch, one from A's held-out policy with its discriminator and
   critic (``pipeline.gail.warm``: what a retraining does), and one from the policy alone (D and the critic
   fresh, as retrainings did before they were saved).

Both are scored on the cluster's *test* flights (never seen by training, nor by the rule): a mean-action rollout
from each test flight's start at M = 0, 0.2, 0.5, 0.7, its DTW-matched 3-D RMSE against the actual track
(``pipeline.gail.validation.held_out_score``'s measure, the evaluation's). A: the first month's test flights; B:
the second month's. Prints wall times, their ratio, the RMSE per M and the paired difference per M with a 95 %
bootstrap CI over test flights. Writes nothing to the lake.

    .venv/bin/python bench/time_to_model.py --data-root DATA [--preset quick] [--cluster KEY] [--seed-replicate 0]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_routes  # noqa: E402
from pipeline.gail.config import GailConfig  # noqa: E402
from pipeline.gail.data import TrainingData, load_training_data, seed_of_key  # noqa: E402
from pipeline.gail.expert import ExpertSet, expert_from_enriched  # noqa: E402
from pipeline.gail.stopping import SCORE_KEY  # noqa: E402
from pipeline.gail.train import train_bc_policy, train_gail_policy  # noqa: E402
from pipeline.gail.validation import held_out_starts, held_out_table  # noqa: E402
from pipeline.gail.warm import WarmStart  # noqa: E402
from pipeline.gail.weather_torch import TorchWeather  # noqa: E402
from pipeline.lake import DataLake  # noqa: E402
from pipeline.warehouse import ENRICHED_TRAJECTORIES, Warehouse  # noqa: E402

M_VALUES = (0.0, 0.2, 0.5, 0.7)


def _month_of_flights(ex: ExpertSet) -> np.ndarray:
    first = ex.time_s[ex.offsets[:-1]]
    return np.array([np.datetime64(int(t), "s").astype("datetime64[M]").astype(str) for t in first])


def _months_subset(ex: ExpertSet | None, months: set[str]) -> ExpertSet | None:
    if ex is None:
        return None
    keep = np.flatnonzero(np.isin(_month_of_flights(ex), sorted(months)))
    return ex.subset(keep) if len(keep) else None


def restrict(data: TrainingData, months: tuple[str, ...]) -> TrainingData:
    """The training data as the lake held it when only ``months`` had landed."""
    return dataclasses.replace(data, expert=_months_subset(data.expert, set(months)),
                               held_out=_months_subset(data.held_out, set(months)), months=tuple(months))


def test_scores(policy, test: ExpertSet, data: TrainingData, cfg: GailConfig) -> dict[float, np.ndarray]:
    """Per M: the 3-D RMSE (m) of each test flight's mean-action rollout from its start at M."""
    weather = None if data.cube is None else TorchWeather(data.cube)
    return {m: held_out_table(policy, held_out_starts(test, (m,), test.n_flights), weather, data.route,
                              max_steps=cfg.max_points, box_margin_deg=cfg.box_margin_deg)[0]["rmse_3d_m"].to_numpy()
            for m in M_VALUES}


def train(data: TrainingData, cfg: GailConfig, seed: int, warm: WarmStart | None = None, scored: list | None = None):
    """(GAIL result, its times and stopping summary) of BC + GAIL from ``warm`` (its learners too, where it has
    them) or from scratch. ``scored``: a list that receives (iteration, a copy of the policy, its held-out score)
    at every held-out score."""
    t0 = time.perf_counter()
    bc, rep = train_bc_policy(data, cfg, False, seed, "cpu", warm=warm)
    t_bc = time.perf_counter() - t0
    keep = None if scored is None else (lambda it, pol, s: scored.append((it, copy.deepcopy(pol).cpu(), s)))
    res = train_gail_policy(data, bc, cfg, seed, "cpu", warm=warm is not None and warm.warm,
                            warm_learners=None if warm is None else warm.learners, on_score=keep)
    wall = time.perf_counter() - t0
    kept = res.stopping.get("best_step") if res.stopping.get("rule") == "held_out" else len(res.history)
    curve = " ".join(f"{int(c['step'])}:{c[SCORE_KEY] / 1000:.1f}" for c in res.stopping.get("curve", ()))
    return res, {"wall_s": wall, "bc_s": t_bc, "bc_epochs": rep.epochs, "validation": rep.validation,
                 "iterations": len(res.history), "kept": kept, **({"held_out_curve_km": curve} if curve else {})}


def test_curve(scored: list, test: ExpertSet, data: TrainingData, cfg: GailConfig) -> None:
    """Print, for every policy the rule scored, its held-out score and its test 3-D RMSE per M: what any rule
    stopping at that check would have kept (the scores after training, so they do not enter its wall time)."""
    print(f"  {'iteration':>9} | held-out {SCORE_KEY} | test 3-D RMSE at M = {', '.join(map(str, M_VALUES))} | pooled")
    for it, pol, s in scored:
        t = test_scores(pol, test, data, cfg)
        per_m = " / ".join(f"{t[m].mean():,.0f}" for m in M_VALUES)
        print(f"  {it:>9} | {s[SCORE_KEY]:>12,.0f} m | {per_m} | {np.concatenate(list(t.values())).mean():,.0f} m")


def paired(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, n_boot: int = 2000) -> tuple[float, float, float]:
    """Mean of b − a with a 95 % bootstrap CI over flights."""
    d = b - a
    boots = d[rng.integers(0, len(d), size=(n_boot, len(d)))].mean(1)
    return float(d.mean()), float(np.quantile(boots, 0.025)), float(np.quantile(boots, 0.975))


def report(name_a: str, a: dict, name_b: str, b: dict, rng) -> None:
    print(f"  {'M':>4} | {name_a:>14} | {name_b:>14} | {name_b} − {name_a} (95 % CI), m")
    for m in M_VALUES:
        d, lo, hi = paired(a[m], b[m], rng)
        print(f"  {m:>4} | {a[m].mean():>14,.0f} | {b[m].mean():>14,.0f} | {d:+,.0f} [{lo:+,.0f}, {hi:+,.0f}]")
    pa, pb = np.concatenate([a[m] for m in M_VALUES]), np.concatenate([b[m] for m in M_VALUES])
    print(f"  pooled: {pa.mean():,.0f} vs {pb.mean():,.0f} m ({100 * (pb.mean() / pa.mean() - 1):+.1f} %)")


def _field_values(pairs: list[str]) -> dict:
    """``FIELD=VALUE`` strings as GailConfig overrides. VALUE is read as JSON (``0.25``, ``true``, ``null``,
    ``[0, 0.5]`` for a tuple), else as a string; an integer given for a float field becomes a float."""
    defaults = {f.name: f.default for f in dataclasses.fields(GailConfig)}
    out = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or name not in defaults:
            raise SystemExit(f"--set {pair}: give FIELD=VALUE with FIELD a GailConfig field")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        if isinstance(value, list):
            value = tuple(value)
        elif isinstance(defaults[name], float) and type(value) is int:
            value = float(value)
        out[name] = value
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data-root", required=True)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--cluster", help="cluster key (default: the one with the most training flights)")
    ap.add_argument("--seed-replicate", type=int, default=0, help="TRAINING_SEED of the policies")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--bc-max-pairs", type=int, default=100_000, help="BC pairs per epoch under the held-out rule")
    ap.add_argument("--min-iterations", type=int, default=None,
                    help="GAIL iterations before the rule may stop (default: the preset's eval_min_iterations)")
    ap.add_argument("--patience", type=int, default=None, help="the rule's patience (default: the preset's)")
    ap.add_argument("--warm-min-iterations", type=int, default=None,
                    help="a warm start's GAIL iterations before the rule may stop (default: the preset's)")
    ap.add_argument("--warm-patience", type=int, default=None, help="a warm start's patience (default: the preset's)")
    ap.add_argument("--warm-bc-epochs", type=int, default=None,
                    help="a warm start's BC epoch cap (default: the preset's; 0 = GAIL from the previous policy as it is)")
    ap.add_argument("--warm-max-kl", type=float, default=None, help="a warm start's trust region (default: max_kl)")
    ap.add_argument("--fractions", default=None,
                    help="start fractions M the rule scores, e.g. 0,0.2,0.5,0.7 (default: the preset's); several "
                         "sets separated by ';' are each trained and scored in A against the one fixed budget "
                         "(B starts from the first)")
    ap.add_argument("--policy-average", default=None,
                    help="the rule's policy_average (pipeline.gail.averaging; default: the preset's); several values "
                         "separated by ';' are each trained in A, for every set of --fractions")
    ap.add_argument("--max-kl", default=None,
                    help="the rule's trust region (default: the preset's max_kl; the fixed budget keeps the preset's); "
                         "several values separated by ';' are each trained in A, for every set and average")
    ap.add_argument("--iterations", type=int, default=None,
                    help="the rule's GAIL iteration cap (default: the preset's n_iterations)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="any other GailConfig field of the rule's runs, its value as JSON, e.g. bc_anchor_weight=0.25 "
                         "or eval_fractions=[0,0.5] (repeatable; the fixed budget keeps the preset's)")
    ap.add_argument("--fixed-average", type=float, default=0.0,
                    help="the fixed budget's policy_average (default 0: the iterate, as the paper keeps it)")
    ap.add_argument("--test-curve", action="store_true",
                    help="A: also score every policy the rule scored on the test flights, after training")
    ap.add_argument("--skip-fixed", action="store_true",
                    help="A: train the rule's variants only (no fixed budget, so no paired differences)")
    ap.add_argument("--parts", default="A,B",
                    help="A (the first month only), A,B (B starts from A's policy), or B (A's fixed budget skipped)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    lake = DataLake(args.data_root)
    wh = Warehouse(lake)
    routes = load_routes(lake.routes_path)
    clusters, split = wh.clusters(), wh.split()
    train_ids = set(split.loc[split["split"] == "train", "flight_id"])
    key = args.cluster or clusters[clusters["flight_id"].isin(train_ids)]["cluster_key"].value_counts().index[0]
    route = wh.route_of_cluster(key)
    data = load_training_data(lake, routes, route, key)
    months = data.months
    if len(months) < 2:
        raise SystemExit(f"{args.data_root}: the flights of {key} span {list(months)}; B needs two months")
    test_ids = wh.split_flight_ids(route, key, "test")
    test = expert_from_enriched(wh.read_months(ENRICHED_TRAJECTORIES, filters=[("flight_id", "in", test_ids)]),
                                test_ids, inputs=data.inputs.inputs)
    seed = seed_of_key(key, args.seed_replicate)
    fraction_sets = [None] if args.fractions is None else [tuple(float(x) for x in f.split(","))
                                                            for f in args.fractions.split(";")]
    averages = [None] if args.policy_average is None else [float(a) for a in args.policy_average.split(";")]
    kls = [None] if args.max_kl is None else [float(k) for k in args.max_kl.split(";")]
    variants = [(f, a, k) for f in fraction_sets for a in averages for k in kls]
    fractions, average, max_kl = variants[0]
    rule = {k: v for k, v in (("eval_min_iterations", args.min_iterations), ("eval_patience", args.patience),
                              ("warm_min_iterations", args.warm_min_iterations),
                              ("warm_eval_patience", args.warm_patience), ("warm_max_kl", args.warm_max_kl),
                              ("warm_bc_epochs", args.warm_bc_epochs),
                              ("eval_fractions", fractions), ("policy_average", average), ("max_kl", max_kl),
                              ("n_iterations", args.iterations))
            if v is not None}
    extra = _field_values(args.set)
    rule.update(extra)
    parts = {x.strip().upper() for x in args.parts.split(",")}
    if parts not in ({"A"}, {"A", "B"}, {"B"}):
        raise SystemExit(f"--parts {args.parts}: give A, A,B or B")
    held = GailConfig.from_preset(args.preset, stopping="held_out", warm_start=True,
                                  bc_max_pairs_per_epoch=args.bc_max_pairs, **rule)
    # the fixed budget as the preset ran before the rule: every pair in every BC epoch, k-fold CV, every iteration
    preset = GailConfig.from_preset(args.preset)
    fixed = dataclasses.replace(held, stopping="fixed", bc_max_pairs_per_epoch=0, warm_start=False,
                                policy_average=args.fixed_average,
                                **{k: getattr(preset, k) for k in ("max_kl", "n_iterations", *extra)})
    first = restrict(data, months[:1])
    test_first, test_second = _months_subset(test, {months[0]}), _months_subset(test, {months[1]})
    rng = np.random.default_rng(0)
    print(f"cluster {key}: {first.expert.n_flights} training / {first.held_out.n_flights if first.held_out else 0} "
          f"calibration / {test_first.n_flights} test flights in {months[0]}; {data.expert.n_flights} / "
          f"{data.held_out.n_flights if data.held_out else 0} / {test_second.n_flights} with {months[1]}; "
          f"preset {args.preset}, torch threads {args.threads}; rule every {held.eval_every}, patience "
          f"{held.eval_patience}, min {held.eval_min_iterations} iterations (warm: patience {held.warm_eval_patience}, "
          f"min {held.warm_min_iterations}; fractions {held.eval_fractions})")

    curves: list[list] = [[] for _ in variants]
    res_held, t_held = train(first, held, seed, scored=curves[0] if args.test_curve else None)
    if "A" in parts:
        if not args.skip_fixed:
            res_fixed, t_fixed = train(first, fixed, seed)
            fixed_scores = test_scores(res_fixed.policy, test_first, first, fixed)
            print(f"\nA. {months[0]}: fixed budget {t_fixed}")
        else:
            print(f"\nA. {months[0]}: fixed budget not trained (--skip-fixed)")
        for i, (f, a, k) in enumerate(variants):
            cfg = held if i == 0 else dataclasses.replace(
                held, **({} if f is None else {"eval_fractions": f}), **({} if a is None else {"policy_average": a}),
                **({} if k is None else {"max_kl": k}))
            res, t = (res_held, t_held) if i == 0 else train(first, cfg, seed,
                                                             scored=curves[i] if args.test_curve else None)
            print(f"   held-out rule, fractions {cfg.eval_fractions}, policy average {cfg.policy_average}, max_kl "
                  f"{cfg.max_kl}, iteration cap {cfg.n_iterations}: {t}")
            scores = test_scores(res.policy, test_first, first, cfg)
            if args.skip_fixed:
                pooled = np.concatenate(list(scores.values())).mean()
                print("   test 3-D RMSE at M = " + " / ".join(f"{scores[m].mean():,.0f}" for m in M_VALUES)
                      + f" m, pooled {pooled:,.0f} m")
            else:
                print(f"   training wall time, held-out / fixed: {t['wall_s'] / t_fixed['wall_s']:.3f}")
                report("fixed", fixed_scores, "held-out", scores, rng)
            if args.test_curve:
                test_curve(curves[i], test_first, first, cfg)
    else:
        print(f"\nA. {months[0]}: held-out rule {t_held}")
    if "B" not in parts:
        return
    record = {"from": "previous_policy", "months": [months[0]]}
    learners = {"disc": res_held.discriminator.state_dict(), "critic": res_held.critic.state_dict()}
    res_scratch, t_scratch = train(data, held, seed)
    res_warm, t_warm = train(data, held, seed, WarmStart(res_held.policy, record, learners))
    res_alone, t_alone = train(data, held, seed, WarmStart(res_held.policy, record))
    print(f"\nB. {months[0]} + {months[1]}: from scratch {t_scratch}\n   warm start with D and the critic {t_warm}"
          f"\n   warm start from the policy alone {t_alone}")
    print(f"   retraining wall time / scratch: warm {t_warm['wall_s'] / t_scratch['wall_s']:.3f}, policy alone "
          f"{t_alone['wall_s'] / t_scratch['wall_s']:.3f}")
    scratch = test_scores(res_scratch.policy, test_second, data, held)
    report("scratch", scratch, "warm", test_scores(res_warm.policy, test_second, data, held), rng)
    report("scratch", scratch, "policy alone", test_scores(res_alone.policy, test_second, data, held), rng)

if __name__ == "__main__":
    main()
