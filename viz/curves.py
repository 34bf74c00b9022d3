"""Training curves of a run from its metrics.jsonl records, with matplotlib: one PNG per question a researcher asks.

Every figure shares the iteration axis and shades the three phases (expert, warm start, diversity). Records of older
runs that lack a field simply leave that figure out.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .colors import skill_color_hex

PHASE_COLORS = {"expert": "#dddddd", "warm_start": "#fff2cc", "diversity": "#ddeeff"}


def _series(records: list[dict], get) -> np.ndarray:
    """``get(record)`` for every record as floats (NaN where missing or None)."""
    out = []
    for r in records:
        try:
            v = get(r)
        except (KeyError, TypeError, IndexError):
            v = None
        out.append(np.nan if v is None else float(v))
    return np.asarray(out, dtype=np.float64)


def _shade_phases(ax, records: list[dict]) -> None:
    it = [r["iteration"] for r in records]
    start = 0
    for k in range(1, len(records) + 1):
        if k == len(records) or records[k]["phase"] != records[start]["phase"]:
            phase = records[start]["phase"]
            ax.axvspan(it[start], it[k - 1] + 1, color=PHASE_COLORS.get(phase, "#ffffff"), zorder=0, lw=0)
            start = k


def _figure(records, rows: int, title: str, *, height: float = 2.6):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(rows, 1, figsize=(8.0, height * rows), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax in axes:
        _shade_phases(ax, records)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("iteration")
    axes[0].set_title(title)
    return fig, axes


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Moving average over ``window`` iterations (at most all of them) that skips NaN (episodes end only in some
    iterations); as long as ``y``."""
    window = min(window, len(y))
    if window <= 1:
        return y
    ok = np.isfinite(y)
    kernel = np.ones(window)
    num = np.convolve(np.where(ok, y, 0.0), kernel, mode="same")
    den = np.convolve(ok.astype(np.float64), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def _groups(records: list[dict]) -> list[str]:
    return next((list(r["sigma_mu"]) for r in records if r.get("sigma_mu")), ["task", "regularizer", "style"])


def _per_skill(records: list[dict], key: str, groups: list[str]) -> np.ndarray:
    """A per-skill field of every record, ``key`` = ``vbar_per_skill`` or ``sigma_mu_per_skill`` ({group: [n]}), as
    [records, groups, skills] (NaN where a record has none, or a None value)."""
    n = len(next(r for r in records if r.get(key))[key][groups[0]])
    out = np.full((len(records), len(groups), n), np.nan)
    for t, r in enumerate(records):
        if r.get(key):
            out[t] = np.asarray([r[key][g] for g in groups], dtype=np.float64)  # None -> NaN
    return out


def constraint_ratios(records: list[dict], alpha) -> np.ndarray | None:
    """vbar^{j,z} / (alpha^j v*_j) of every record, group j and skill z [records, groups, skills] (>= 1: the
    constraint is met; NaN where a record has no per-skill values or no v* yet), or None when no record has them."""
    if not any(r.get("vbar_per_skill") and r.get("v_star") for r in records):
        return None
    import torch

    from dominic_newton.algo.dominic import constraint_ratio

    groups = _groups(records)
    vbar = _per_skill(records, "vbar_per_skill", groups)
    v_star = np.full((len(records), len(groups)), np.nan)  # no v* yet: a NaN target, a NaN ratio
    for t, r in enumerate(records):
        if r.get("v_star"):
            v_star[t] = np.asarray([r["v_star"][g] for g in groups], dtype=np.float64)
    return constraint_ratio(torch.from_numpy(vbar), torch.from_numpy(v_star), tuple(alpha)).numpy()


SETTLE_WINDOW = 300
"""The late iterations a constraint summary covers by default (the issue's and the sweeps' last 300)."""


def constraint_settling(ratios: np.ndarray, last: int = SETTLE_WINDOW) -> dict:
    """How well the constraints held over the last ``last`` records of ``constraint_ratios`` [records, m, n]:
    ``met_share`` [n], each skill's share of the records in which it met all m constraints (ratio >= 1), and
    ``worst_swing`` [m], the peak-to-peak range of the worst skill's ratio per group (max - min over the records of
    min over skills), and ``group_met_share`` [m], per group the lowest share of the records in which a skill met
    that group's constraint (which group keeps the worst skill from meeting all). A record with a NaN ratio counts as
    not met, and is left out of the swing."""
    window = ratios[-last:]
    met_group = np.nan_to_num(window, nan=-np.inf) >= 1.0  # [records, m, n]
    worst = np.nanmin(window, axis=2)  # [records, m]
    return dict(
        records=len(window),
        met_share=met_group.all(axis=1).mean(axis=0).tolist(),
        worst_swing=(np.nanmax(worst, axis=0) - np.nanmin(worst, axis=0)).tolist(),
        group_met_share=met_group.mean(axis=0).min(axis=1).tolist(),
    )


LOOP_TREND = 21
"""The centred moving average [iterations] that ``constraint_loop`` takes as a constraint ratio's trend."""


def constraint_loop(
    records: list[dict], alpha, *, last: int = SETTLE_WINDOW, trend: int = LOOP_TREND, max_lag: int = 80
) -> dict[str, dict]:
    """The constraint loop of a run's diversity phase, measured per group from its records: what the multiplier sees
    and how the policy answers it. Per group (a dict keyed by the record's group names):

    - ``noise``: the standard deviation of each skill's ratio vbar / (alpha v*) about its trend (a centred
      ``trend``-iteration moving average) over the last ``last`` diversity iterations, the mean over skills;
    - ``correlation_time``: the first lag [iterations] at which that residual's autocorrelation falls below 1/e
      (mean over skills), how long one noisy reading persists;
    - ``response_lag`` and ``response_correlation``: the lag k in [0, ``max_lag``] at which the change of sigma(mu)
      over one iteration correlates best with the change of the (5-iteration smoothed) ratio k iterations later, over
      the whole phase (mean over skills), how long the policy takes to answer the multiplier;
    - ``ratio_mean``, ``ratio_min``, ``sigma_mean``, ``sigma_min``, ``sigma_max`` over the last ``last``.

    None for a group where the run has no diversity phase long enough (``trend`` + 2 records)."""
    diversity = [r for r in records if r["phase"] == "diversity"]
    groups = _groups(records)
    if len(diversity) < trend + 2:
        return {g: None for g in groups}
    ratios = constraint_ratios(diversity, alpha)  # [T, m, n]
    sigma = _per_skill(diversity, "sigma_mu_per_skill", groups)
    out = {}
    half = trend // 2
    for j, g in enumerate(groups):
        r, s = ratios[:, j, :], sigma[:, j, :]
        late = r[-last:]
        kernel = np.ones(trend) / trend
        smooth = np.stack([np.convolve(late[:, z], kernel, mode="same") for z in range(late.shape[1])], axis=1)
        resid = (late - smooth)[half:-half]  # where the trend's window is whole
        resid = resid - resid.mean(axis=0)
        lags = np.arange(1, min(len(resid) // 2, 50))
        ac = np.array([np.mean([_corr(resid[:-k, z], resid[k:, z]) for z in range(resid.shape[1])]) for k in lags])
        below = np.nonzero(ac < np.exp(-1.0))[0]
        rs = np.stack([_smooth(r[:, z], 5) for z in range(r.shape[1])], axis=1)
        ds, dr = np.diff(s, axis=0), np.diff(rs, axis=0)
        # a skill whose sigma(mu) never moves (at its floor, say) has no correlation: left out of the mean
        cc = [
            _finite_mean([_corr(ds[: len(ds) - k, z], dr[k:, z]) for z in range(ds.shape[1])])
            for k in range(min(max_lag, len(ds) - 2) + 1)
        ]
        best = int(np.nanargmax(cc)) if np.isfinite(cc).any() else 0
        out[g] = dict(
            noise=float(resid.std(axis=0).mean()),
            correlation_time=int(lags[below[0]]) if len(below) else None,
            response_lag=best,
            response_correlation=float(cc[best]),
            ratio_mean=float(np.nanmean(late)),
            ratio_min=float(np.nanmin(late)),
            sigma_mean=float(np.nanmean(s[-last:])),
            sigma_min=float(np.nanmin(s[-last:])),
            sigma_max=float(np.nanmax(s[-last:])),
        )
    return out


def _finite_mean(values: list[float]) -> float:
    """The mean of the finite values; NaN where there are none (without numpy's warning for an empty mean)."""
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson's correlation of two series; NaN where either is constant or has NaN."""
    a, b = a - np.mean(a), b - np.mean(b)
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 0 else float("nan")


def training_summary(records: list[dict], alpha, window: int = SETTLE_WINDOW, *, feasible_window: int) -> dict:
    """A run's records in brief: its last iteration, the training success over its last 50 records, its last
    diversity and worst-skill constraint ratios, how its constraints held over the last ``window`` diversity
    iterations (``constraint_settling``; None before the diversity phase) and its best feasible iterate
    (``metrics.best_feasible_iterate`` over ``feasible_window`` iterations; None where it had none)."""
    from dominic_newton.metrics import best_feasible_iterate

    last = records[-1]
    diversity = [r for r in records if r["phase"] == "diversity"][-window:]
    successes = [r["success_rate"] for r in records[-50:] if r["success_rate"] is not None]
    ratios = constraint_ratios(diversity, alpha) if diversity else None
    return dict(
        iteration=last["iteration"],
        success_rate_last_50=sum(successes) / len(successes) if successes else None,
        diversity=last["diversity"],
        constraint_min=last["constraint_min"],
        settling=None if ratios is None else constraint_settling(ratios, window),
        best_feasible=best_feasible_iterate(records, tuple(alpha), feasible_window),
    )


def plot_training_curves(records: list[dict], alpha, out_dir: str | Path, *, smooth: int = 10) -> list[Path]:
    """Write the run's training figures into ``out_dir``; returns the PNG paths written.

    Args:
        records: metrics.jsonl records (``dominic_newton.metrics`` documents the fields), in iteration order.
        alpha: optimality ratios alpha^j of the run [m] (config.yaml's dominic.alpha).
        out_dir: folder for the PNGs.
        smooth: moving-average window (iterations) of the noisy episode statistics.

    Figures: ``success.png`` (success rate, final distance, curriculum level), ``returns.png`` (undiscounted
    episode return per group), ``constraints.png`` (vbar^{j,z} / (alpha^j v*_j) per skill and group: >= 1 is met),
    ``sigma_mu.png`` (sigma(mu^{j,z}) per skill and group), ``diversity.png`` (mean nearest-other distance of psi)
    and ``reward_terms.png`` (mean of each reward term per step).
    """
    if not records:
        raise ValueError("plot_training_curves: no records (an empty metrics.jsonl)")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    it = np.asarray([r["iteration"] for r in records])
    groups = _groups(records)
    written = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append(out / name)

    fig, ax = _figure(records, 3, "Navigation")
    ax[0].plot(it, _smooth(_series(records, lambda r: r["success_rate"]), smooth), color="C2")
    ax[0].set_ylabel("success rate")
    ax[0].set_ylim(-0.02, 1.02)
    ax[1].plot(it, _smooth(_series(records, lambda r: r["final_distance"]), smooth), color="C3")
    ax[1].set_ylabel("final distance [m]")
    ax[2].plot(it, _series(records, lambda r: r["terrain_level"]), color="C4")
    ax[2].set_ylabel("curriculum level")
    save(fig, "success.png")

    fig, ax = _figure(records, len(groups), "Episode return per group (undiscounted)")
    for j, g in enumerate(groups):
        ax[j].plot(it, _smooth(_series(records, lambda r, g=g: r["mean_return"][g]), smooth), color=f"C{j}")
        ax[j].set_ylabel(g)
    save(fig, "returns.png")

    ratios = constraint_ratios(records, alpha)
    if ratios is not None:
        fig, ax = _figure(records, len(groups), "Constraint satisfaction vbar / (alpha v*) per skill (>= 1: met)")
        for j, g in enumerate(groups):
            for z in range(ratios.shape[2]):
                ax[j].plot(it, ratios[:, j, z], color=skill_color_hex(z), lw=1.0, label=f"skill {z}")
            ax[j].axhline(1.0, color="black", lw=1.0, ls="--")
            ax[j].set_ylabel(f"{g} (alpha {alpha[j]:g})")
        ax[0].legend(fontsize="x-small", ncol=4, loc="lower right")
        save(fig, "constraints.png")

    if any(r.get("sigma_mu_per_skill") for r in records):
        n = len(next(r for r in records if r.get("sigma_mu_per_skill"))["sigma_mu_per_skill"][groups[0]])
        fig, ax = _figure(records, len(groups), "sigma(mu) per skill (1: extrinsic only)")
        for j, g in enumerate(groups):
            for z in range(n):
                y = _series(records, lambda r, g=g, z=z: r["sigma_mu_per_skill"][g][z])
                ax[j].plot(it, y, color=skill_color_hex(z), lw=1.0)
            ax[j].set_ylabel(g)
            ax[j].set_ylim(-0.02, 1.02)
        save(fig, "sigma_mu.png")

    div = _series(records, lambda r: r["diversity"])
    if np.isfinite(div).any():
        fig, ax = _figure(records, 1, "Diversity: mean distance of psi^z to its nearest other skill", height=3.0)
        ax[0].plot(it, div, color="C0")
        ax[0].set_ylabel("diversity")
        save(fig, "diversity.png")

    terms = next((list(r["reward_terms"]) for r in records if r.get("reward_terms")), None)
    if terms:
        fig, ax = _figure(records, 1, "Reward terms (mean per step)", height=4.0)
        for k, name in enumerate(terms):
            y = _series(records, lambda r, name=name: r["reward_terms"][name])
            ax[0].plot(it, y, label=name, color=f"C{k % 10}", ls="-" if k < 10 else "--")
        ax[0].set_yscale("log")
        ax[0].legend(fontsize="x-small", ncol=3, loc="lower right")
        save(fig, "reward_terms.png")
    return written


def plot_run_comparison(runs: dict[str, tuple[list[dict], list[float]]], out_dir: str | Path, *, smooth: int = 10):
    """Set several runs side by side, one colour per run; returns the PNG paths written.

    Args:
        runs: label -> (metrics.jsonl records, the run's alpha), in the order of the legend.
        out_dir: folder for the PNGs.
        smooth: moving-average window (iterations) of the noisy episode statistics.

    Figures: ``compare_navigation.png`` (success rate, final distance, diversity of psi), ``compare_returns.png``
    (episode return per group), ``compare_policy.png`` (the policy's action std on a log axis and, where a run has
    multipliers, sigma(mu) per group averaged over the skills) and, where a run has per-skill values,
    ``compare_constraints.png`` (the worst skill's vbar / (alpha v*) per group, each run against its own alpha: >= 1
    is met).
    """
    import matplotlib.pyplot as plt

    empty = [label for label, (records, _) in runs.items() if not records]
    if empty:
        raise ValueError(f"plot_run_comparison: no records for {', '.join(empty)} (an empty metrics.jsonl)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    groups = _groups(next(iter(runs.values()))[0])

    def rows_of(records: list[dict], alpha) -> dict[str, list[np.ndarray] | None]:
        """One run's curves, a list of rows per figure (None: the run has no such values)."""
        ratios = constraint_ratios(records, alpha)
        if ratios is not None:
            with warnings.catch_warnings():  # records without per-skill values are all NaN: their minimum stays NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                worst = np.nanmin(ratios, axis=2)
        return {
            "compare_navigation.png": [
                _smooth(_series(records, lambda r: r["success_rate"]), smooth),
                _smooth(_series(records, lambda r: r["final_distance"]), smooth),
                _series(records, lambda r: r["diversity"]),
            ],
            "compare_returns.png": [
                _smooth(_series(records, lambda r, g=g: r["mean_return"][g]), smooth) for g in groups
            ],
            "compare_policy.png": [
                _series(records, lambda r: r["action_std"]),
                *(_series(records, lambda r, g=g: r["sigma_mu"][g]) for g in groups),
            ],
            "compare_constraints.png": None if ratios is None else list(worst.T),
        }

    curves = {
        label: ([r["iteration"] for r in records], rows_of(records, alpha)) for label, (records, alpha) in runs.items()
    }
    figures = [
        ("compare_navigation.png", "Navigation and diversity", ["success rate", "final distance [m]", "diversity"]),
        ("compare_returns.png", "Episode return per group (undiscounted)", groups),
        ("compare_policy.png", "Action noise and multipliers", ["action std", *(f"sigma(mu) {g}" for g in groups)]),
        ("compare_constraints.png", "The worst skill's vbar / (alpha v*) per group (>= 1: met)", groups),
    ]
    written = []
    for name, title, ylabels in figures:
        # a run keeps its colour in every figure, also where another run is missing
        drawn = [(k, label, it, rows[name]) for k, (label, (it, rows)) in enumerate(curves.items()) if rows[name]]
        if not drawn:
            continue
        fig, ax = _figure([], len(ylabels), title)  # no phase shading: the runs' phases may differ
        for k, label, it, rows in drawn:
            for j, y in enumerate(rows):
                ax[j].plot(it, y, color=f"C{k % 10}", label=label if j == 0 else None)
        for j, ylabel in enumerate(ylabels):
            ax[j].set_ylabel(ylabel)
            if name == "compare_constraints.png":
                ax[j].axhline(1.0, color="black", lw=1.0, ls="--")
        if name == "compare_policy.png":  # a scale: a run whose noise diverges stays on the axis beside the others
            ax[0].set_yscale("log")
        ax[0].legend(fontsize="x-small", loc="best")
        fig.tight_layout()
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append(out / name)
    return written
