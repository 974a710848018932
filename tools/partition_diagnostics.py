"""Why the DPGMM's regions lose to EM-GMM in the same MDS space; one JSON line, a figure.

On the scenario's network (the default one unless --set network.path=...), with
the MDS embedding and trip ends `cosim partition` uses (both cached), this fits
DPGMM chains at --chains seeds and, for each chain, scores (the paper's
in-cluster mean travel time to the region centre, the per-cluster std, and the
ARI against the locations the trip ends were drawn from, diffuse ends left out):

- `predictive`: regions as `cosim partition` makes them (each link to the
  component of highest posterior predictive, components under
  `partition.min_region_points` trip ends left out);
- `labels`: the sampler's own last labels of the trip ends, no link rule;
- `polished`: EM-GMM started from the chain's components at its K;
- `nearest_mean`: each link to the nearest mean (MDS space) of those components;
- `travel_rule`: each link to the `predictive` region centre it reaches soonest;
- `located`: a chain fitted on the located trip ends only (no diffuse ends);
- the baselines at the chain's K: k-means on coordinates (also under the
  travel-time link rule, `kmeans_travel_rule`), EM-GMM and k-means in MDS space.

With --learn-hyper the chains also draw the concentration (Gamma(1, 1) prior)
and the prior scale (log-uniform) after each sweep, so K is the one the
posterior supports under those priors rather than the one `partition.alpha`
and `partition.cov_shrink` impose; --sweeps sets the chain length.

It also measures how thin each location's trip ends are in the MDS space: the
share of their variance in the first 2 and 4 principal directions, and how
many distinct links they sit on.

It writes OUT/diagnostics.json and OUT/dpgmm_trace.png (K, the log joint
density and, with --learn-hyper, the learned cov_shrink and alpha against the
sweep, one line per chain).

With --likelihood-power ZETA each trip end's likelihood is raised to ZETA
(a coarsened posterior: `DPGMM(likelihood_power=...)`); `ess` takes ZETA from
the trip ends' effective sample size over their links (`repeat_ess_power`).

Usage: python tools/partition_diagnostics.py [--chains 4] [--sweeps N] [--learn-hyper]
       [--likelihood-power ZETA|ess] [--no-located] [--set KEY=VALUE ...]
       [--out results/partition_diagnostics]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]


def _score_labels(travel: Any, point_links: NDArray[np.int64], labels: NDArray[np.int64],
                  embedding: NDArray[np.float64], means: NDArray[np.float64]
                  ) -> tuple[float, float]:  # fmt: skip
    """The paper's score for trip ends grouped by `labels` (no rule for other links):
    each group's centre is its own trip-end link nearest its mean."""
    groups = np.unique(labels)
    centres = []
    for k in groups:
        own = np.unique(point_links[labels == k])
        d2 = ((embedding[own] - means[k]) ** 2).sum(axis=1)
        centres.append(own[np.argmin(d2)])
    to_centre = travel.to_links(np.asarray(centres, np.int64))
    row = np.searchsorted(groups, labels)
    tt = to_centre[row, point_links]
    per_group = np.array([tt[row == i].mean() for i in range(groups.size)])
    return float(tt.mean()), float(per_group.std())


def _thinness(embedding: NDArray[np.float64], point_links: NDArray[np.int64],
              names: NDArray[np.str_], located: NDArray[np.bool_]) -> dict[str, Any]:
    """Per location: trip ends, distinct links, variance share of the first 2 and 4
    principal directions of its trip ends in the MDS space; the same for all links."""
    def shares(x: NDArray[np.float64]) -> list[float]:
        ev = np.clip(np.linalg.eigvalsh(np.cov(x, rowvar=False))[::-1], 0.0, None)
        return [round(float(ev[:m].sum() / ev.sum()), 3) for m in (2, 4)]

    links = point_links[located]
    out: dict[str, Any] = {"all_links": dict(zip(("top2", "top4"), shares(embedding),
                                                 strict=True))}  # fmt: skip
    for name in sorted(set(names.tolist())):
        mine = links[names == name]
        top2, top4 = shares(embedding[mine])
        out[name] = {"trip_ends": int(mine.size), "links": int(np.unique(mine).size),
                     "top2": top2, "top4": top4}  # fmt: skip
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--sweeps", type=int, default=None, help="default partition.sweeps")
    parser.add_argument("--learn-hyper", action="store_true",
                        help="sample alpha and the prior scale with the labels")
    parser.add_argument("--likelihood-power", default="1",
                        help="zeta: each trip end's likelihood raised to this power; 'ess' "
                             "for the trip ends' effective sample size over their links")
    parser.add_argument("--no-located", action="store_true",
                        help="skip the chains fitted on located trip ends only")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "partition_diagnostics")
    args = parser.parse_args()

    from sklearn.metrics import adjusted_rand_score
    from sklearn.mixture import GaussianMixture

    from cosim._io import atomic_path, cache_dir, ensure_output_dir, file_digest, write_text_atomic
    from cosim.config import load_config
    from cosim.demand.build import load_network, network_file
    from cosim.demand.synthetic import DIFFUSE
    from cosim.errors import CosimError
    from cosim.partition.baselines import fit_baseline
    from cosim.partition.dpgmm import DPGMM, repeat_ess_power
    from cosim.partition.evaluate import centre_links, regions_by_travel_time, score_partition
    from cosim.partition.pipeline import _distances, _embedding, _regions, _trip_ends
    from cosim.paths import TravelTimeOracle

    try:
        config = load_config(None, args.set)
        net_path = network_file(config)
        graph = load_network(net_path)
        part = config.partition
        cache = cache_dir() / "partition"
        net_key = file_digest(net_path)
        embedding = _embedding(_distances(graph, net_path, net_key, cache), net_key, cache, part)
        point_links, truth = _trip_ends(config, graph)
    except CosimError as exc:
        print(f"partition_diagnostics: error: {exc}", file=sys.stderr)
        return 2
    travel = TravelTimeOracle(graph)
    predictive_rule = dataclasses.replace(part, link_rule="predictive", centre="mean")
    located = truth != DIFFUSE
    points = embedding[point_links]
    try:
        zeta = (repeat_ess_power(points) if args.likelihood_power == "ess"
                else float(args.likelihood_power))  # fmt: skip
    except ValueError:
        print(f"partition_diagnostics: error: --likelihood-power {args.likelihood_power!r}: "
              "need a number in (0, 1] or 'ess'", file=sys.stderr)
        return 2
    if not 0.0 < zeta <= 1.0:
        print(f"partition_diagnostics: error: --likelihood-power {zeta:g} is not in (0, 1]",
              file=sys.stderr)
        return 2

    def ari(point_regions: NDArray[np.int64]) -> float:
        return float(adjusted_rand_score(truth[located], point_regions[located]))

    def scored(link_region: NDArray[np.int64], centres: NDArray[np.int64]) -> dict[str, Any]:
        s = score_partition(travel, point_links, link_region, centres)
        return {"k": int(np.unique(link_region).size), "tt_s": s.mean_tt_to_center_s,
                "std_s": s.std_cluster_tt_s, "ari": ari(link_region[point_links])}  # fmt: skip

    def fit(x: NDArray[np.float64], seed: int) -> tuple[DPGMM, float]:
        t = time.perf_counter()
        model = DPGMM(alpha=part.alpha, cov_shrink=part.cov_shrink,
                      n_sweeps=args.sweeps or part.sweeps, split_merge=part.split_merge,
                      random_state=seed,
                      sample_alpha=args.learn_hyper, sample_scale=args.learn_hyper,
                      likelihood_power=zeta, group_repeats=part.repeats == "together").fit(x)
        print(f"chain {seed}: " + ", ".join(f"{key} {value:.4g}"
                                            for key, value in model.trace_[-1].items()),
              file=sys.stderr)  # fmt: skip
        return model, time.perf_counter() - t

    chains = []
    for i in range(args.chains):
        seed = part.seed + i
        model, fit_s = fit(points, seed)
        link_region, used, centres = _regions(model, embedding, predictive_rule, travel,
                                              point_links)
        k = int(used.size)
        row: dict[str, Any] = {"seed": seed, "fit_s": round(fit_s, 1),
                               "components": model.n_clusters_, "trace": model.trace_}  # fmt: skip
        row["predictive"] = scored(link_region, centres)
        # Other link rules on the same components: each link to the nearest region
        # mean in the MDS space, or to the region centre it reaches soonest.
        d2 = ((embedding[:, None, :] - model.means_[used][None]) ** 2).sum(axis=2)
        nearest = np.argmin(d2, axis=1)
        row["nearest_mean"] = scored(nearest, centre_links(embedding, model.means_[used],
                                                           nearest))  # fmt: skip
        row["travel_rule"] = scored(regions_by_travel_time(travel, centres, link_region),
                                    centres)  # fmt: skip
        tt, std = _score_labels(travel, point_links, model.labels_, embedding, model.means_)
        row["labels"] = {"k": model.n_clusters_, "tt_s": tt, "std_s": std,
                         "ari": ari(model.labels_)}  # fmt: skip
        big = np.flatnonzero(model.counts_ >= part.min_region_points)
        weights = model.weights_[big] / model.weights_[big].sum()
        gmm = GaussianMixture(big.size, covariance_type="full", weights_init=weights,
                              means_init=model.means_[big],
                              precisions_init=np.linalg.inv(model.covariances_[big]),
                              random_state=seed).fit(points)  # fmt: skip
        polished = gmm.predict(embedding)
        row["polished"] = scored(polished, centre_links(embedding, gmm.means_, polished))
        for name, method, coords in (("kmeans", "kmeans", graph.midpoints_m),
                                     ("gmm", "gmm", embedding),
                                     ("kmeans_mds", "kmeans", embedding)):  # fmt: skip
            base = fit_baseline(method, coords[point_links], coords, k, random_state=seed)
            ok = base.status == "ok"
            row[f"{name}_at_k"] = (scored(base.link_region, base.centres) if ok
                                   else {"status": base.status})  # fmt: skip
            if name == "kmeans" and ok:  # the paper's baseline under the travel-time rule
                row["kmeans_travel_rule"] = scored(
                    regions_by_travel_time(travel, base.centres, base.link_region),
                    base.centres)  # fmt: skip
        if not args.no_located:
            only, _ = fit(points[located], seed)
            only_region, _, only_centres = _regions(only, embedding, predictive_rule, travel,
                                                     point_links[located])
            row["located"] = scored(only_region, only_centres)
        chains.append(row)
        print(f"chain {i}: K {k} ({model.n_clusters_} components), "
              f"tt {row['predictive']['tt_s']:.1f} s against k-means "
              f"{row['kmeans_at_k'].get('tt_s', float('nan')):.1f} s", file=sys.stderr)

    out = ensure_output_dir(args.out)
    import matplotlib.pyplot as plt

    panels = ["K", "log_joint"] + (["cov_shrink", "alpha"] if args.learn_hyper else [])
    labels = {"K": "components K", "log_joint": "log joint density",
              "cov_shrink": "learned cov_shrink (log scale)", "alpha": "learned alpha"}  # fmt: skip
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4))
    for row in chains:
        sweeps = [t["sweep"] for t in row["trace"]]
        for ax, key in zip(axes, panels, strict=True):
            ax.plot(sweeps, [t[key] for t in row["trace"]], label=f"seed {row['seed']}")
    for ax, key in zip(axes, panels, strict=True):
        ax.set_xlabel("sweep")
        ax.set_ylabel(labels[key])
    if args.learn_hyper:
        axes[2].set_yscale("log")
    ax_k = axes[0]
    ax_k.legend()
    fig.tight_layout()
    with atomic_path(out / "dpgmm_trace.png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    write_text_atomic(out / "diagnostics.json", json.dumps(
        {"network": str(net_path), "points": int(point_links.size),
         "located_share": float(located.mean()), "learn_hyper": args.learn_hyper,
         "likelihood_power": zeta,
         "thinness": _thinness(embedding, point_links, truth[located], located),
         "chains": chains}, indent=1) + "\n")  # fmt: skip
    ks = [row["predictive"]["k"] for row in chains]
    summary = {"bench": "partition_diagnostics", "network": net_path.name, "chains": len(chains),
               "likelihood_power": round(zeta, 4),
               "k": ks, "components": [row["components"] for row in chains]}  # fmt: skip
    if args.learn_hyper:
        summary["cov_shrink_last"] = [round(row["trace"][-1]["cov_shrink"], 1) for row in chains]
        summary["alpha_last"] = [round(row["trace"][-1]["alpha"], 2) for row in chains]
    variants = ["predictive", "labels", "polished", "nearest_mean", "travel_rule",
                "kmeans_at_k", "kmeans_travel_rule", "gmm_at_k", "kmeans_mds_at_k"]
    for variant in variants + ([] if args.no_located else ["located"]):
        values = [row[variant].get("tt_s") for row in chains]
        summary[f"tt_s_{variant}"] = [round(v, 1) if v is not None else None for v in values]
        summary[f"ari_{variant}"] = [round(row[variant]["ari"], 3) if "ari" in row[variant]
                                     else None for row in chains]  # fmt: skip
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
