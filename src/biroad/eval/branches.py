"""What BiRoAD's two branches carry (the supplementary's branch analysis): linear probes and activation ratios.

For a trained policy with BiRoAD modules, every row of a held-out store is predicted once while forward hooks
record, per module and per row, the module input ``f`` and the two projected branch updates, ``W_S z_S`` (the same
for both arms) and ``W_A z_A`` (added to the left arm, subtracted from the right), averaged over the module's
calls (denoising steps, stages, tokens). Then:

* **Activation ratios** per role configuration: ``alpha_S = mean ||W_S z_S|| / mean ||f||`` and ``alpha_A = mean
  ||W_A z_A|| / mean ||f||`` over its rows (``biroad.nn.activation_ratios``), averaged over the modules.
* **Linear probes**, one per task family and branch: logistic regression from an arm's projected feature (the
  symmetric update, or ``+W_A z_A`` for the left arm and ``-W_A z_A`` for the right) to that arm's role, fitted on
  half of the family's episodes of each configuration and scored on the other half, then the other way round (the
  rows of an episode stay together). The symmetric update is the same for both arms while their roles differ, so
  its probe is at chance (50%) by construction; the antisymmetric probe shows whether the role is linearly
  readable. A control probe reads the same from the module's *input* difference ``d = (f_L - f_R) / 2`` (``+d``
  for the left arm, ``-d`` for the right), the feature the antisymmetric branch is computed from: where it reads
  the role as well, the branch passes on a role the backbone's features already carry rather than adding one.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from biroad.roles import ROLE_CONFIGS

# The probes of each family, in the tables' order: the two branches' projected updates and the control on the
# module's input difference
_PROBE_LABELS = {
    "antisymmetric": "Antisymmetric features",
    "symmetric": "Symmetric features",
    "difference": "Control: input difference (f_L − f_R)/2",
}
PROBES = tuple(_PROBE_LABELS)


@dataclass
class BranchAnalysis:
    """The analysis of one checkpoint on one store (``analyze_branches``)."""

    checkpoint: str
    method: str
    composition: str
    store: str
    rows: int
    modules: list[str]
    alpha: dict[str, dict[str, float]]  # role configuration -> {"alpha_s", "alpha_a"}, mean over modules
    alpha_per_module: dict[str, dict[str, dict[str, float]]]
    probes: dict[str, dict[str, float]]  # task -> {"symmetric", "antisymmetric", "difference"}: accuracy (0..1)
    probe_mean: dict[str, float] = field(default_factory=dict)  # task-averaged
    train_seed: int = 0  # the run's training seed (files written before it was recorded: read as 0)
    step: int | None = None  # the checkpoint's training step (files written before it was recorded: None)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _branch_modules(policy: Any) -> dict[str, Any]:
    from biroad.nn import BiRoAD

    return {name: m for name, m in policy.named_modules() if isinstance(m, BiRoAD)}


def _fit_probe(x: np.ndarray, y: np.ndarray, steps: int = 300) -> Any:
    """A logistic-regression probe (standardised inputs, L2 1e-3), fitted with L-BFGS; returns a predictor."""
    import torch

    mean, std = x.mean(0), x.std(0) + 1e-6
    xt = torch.as_tensor((x - mean) / std, dtype=torch.float64)
    yt = torch.as_tensor(y, dtype=torch.float64)
    w = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    b = torch.zeros((), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=steps, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(xt @ w + b, yt) + 1e-3 * w.square().sum()
        loss.backward()
        return loss

    opt.step(closure)
    w_, b_ = w.detach().numpy(), float(b.detach())
    return lambda z: (((z - mean) / std) @ w_ + b_) > 0


def _probe_accuracy(features: np.ndarray, roles: np.ndarray, episodes: np.ndarray) -> float:
    """Two-fold accuracy over episodes of a probe from per-arm ``features`` ``(R, 2, D)`` to ``roles`` ``(R, 2)``.

    The folds split each role configuration's episodes in two (every other one), so both folds hold both
    configurations: a fold of one configuration would teach the probe the arm (left: role 0) instead of the role,
    and score it 0% on the other (a store commits a family's base and reversed episodes alternately)."""
    folds: list[list[int]] = [[], []]
    for config in np.unique(roles[:, 0]):
        eps = np.unique(episodes[roles[:, 0] == config])
        if len(eps) < 2:
            raise ValueError("a probe needs at least two episodes of each role configuration of the family")
        folds[0] += list(eps[0::2])
        folds[1] += list(eps[1::2])
    correct = total = 0
    for test_eps in folds:
        test = np.isin(episodes, test_eps)
        x_train, y_train = features[~test].reshape(-1, features.shape[-1]), roles[~test].reshape(-1)
        if len(np.unique(y_train)) < 2:
            raise ValueError("a probe needs both roles among its training rows")
        predict = _fit_probe(x_train, y_train)
        pred = predict(features[test].reshape(-1, features.shape[-1]))
        correct += int((pred == roles[test].reshape(-1).astype(bool)).sum())
        total += pred.size
    return correct / total


def analyze_branches(
    checkpoint: str | Path,
    store: str | Path,
    *,
    tasks: list[str] | None = None,
    batch_size: int = 32,
    seed: int = 0,
) -> BranchAnalysis:
    """Probe and measure the BiRoAD branches of ``checkpoint`` on every row of ``store`` (a held-out store)."""
    import torch

    from biroad.data import KeyposeDataset, iter_batches, open_dataset
    from biroad.eval.rollout import _run_info
    from biroad.policies.checkpoint import load_policy

    policy = load_policy(checkpoint).eval()
    modules = _branch_modules(policy)
    if not modules:
        raise ValueError(f"{checkpoint} has no BiRoAD module (a policy trained with --biroad biroad has)")
    st = open_dataset(store)
    tasks = list(tasks) if tasks else list(st.tasks)
    data = KeyposeDataset.whole_store(st, tasks)
    # per module, per row: sums over the module's calls of the mean norms and of the mean features
    acc: dict[str, dict[str, list]] = {n: defaultdict(list) for n in modules}
    current: dict[str, dict[str, Any]] = {}

    def hook(name):
        def record(module, args, output):
            x = args[0]
            _, br = module.forward(x, return_branches=True)  # the same computation, its branches returned
            b = x.shape[0]
            xf = x.detach().float()
            f_norm = xf.norm(dim=-1).reshape(b, -1).mean(1)
            s, a = br["sym_update"].detach().float(), br["anti_update"].detach().float()
            d = (xf.select(-2, 0) - xf.select(-2, 1)) / 2  # the input difference the antisymmetric branch reads
            entry = current.setdefault(name, {"n": 0})
            parts = {
                "f": f_norm,
                "s_norm": s.norm(dim=-1).reshape(b, -1).mean(1),
                "a_norm": a.norm(dim=-1).reshape(b, -1).mean(1),
                "s": s.reshape(b, -1, s.shape[-1]).mean(1),
                "a": a.reshape(b, -1, a.shape[-1]).mean(1),
                "d": d.reshape(b, -1, d.shape[-1]).mean(1),
            }
            for k, v in parts.items():
                entry[k] = entry.get(k, 0) + v
            entry["n"] += 1

        return record

    handles = [m.register_forward_hook(hook(n)) for n, m in modules.items()]
    meta: dict[str, list] = defaultdict(list)
    gen = torch.Generator().manual_seed(seed)
    try:
        with torch.no_grad():
            for batch in iter_batches(data, batch_size, torch.device("cpu")):
                current.clear()
                policy.reset()
                policy.predict(batch, generator=gen)
                for name, entry in current.items():
                    for k in ("f", "s_norm", "a_norm", "s", "a", "d"):
                        acc[name][k].append((entry[k] / entry["n"]).numpy())
                for k in ("task_id", "role_config", "episode"):
                    meta[k].append(batch[k].numpy())
    finally:
        for h in handles:
            h.remove()
    cols = {k: np.concatenate(v) for k, v in meta.items()}
    feats = {n: {k: np.concatenate(v) for k, v in d.items()} for n, d in acc.items()}
    per_module: dict[str, dict[str, dict[str, float]]] = {}
    for name, f in feats.items():
        per_module[name] = {}
        for c, cfg in enumerate(ROLE_CONFIGS):
            sel = cols["role_config"] == c
            per_module[name][cfg] = {
                "alpha_s": float(f["s_norm"][sel].mean() / f["f"][sel].mean()),
                "alpha_a": float(f["a_norm"][sel].mean() / f["f"][sel].mean()),
            }
    alpha = {
        cfg: {k: float(np.mean([per_module[n][cfg][k] for n in per_module])) for k in ("alpha_s", "alpha_a")}
        for cfg in ROLE_CONFIGS
    }
    # each arm's role: the left arm plays role 0 in the base configuration, role 1 in the reversed one
    roles = np.stack([cols["role_config"], 1 - cols["role_config"]], axis=1)  # (R, 2)
    probes: dict[str, dict[str, float]] = {}
    for t, task in enumerate(st.tasks):
        sel = cols["task_id"] == t
        if not sel.any():
            continue
        sym, anti, diff = [], [], []
        for f in feats.values():
            s, a, d = f["s"][sel], f["a"][sel], f["d"][sel]
            try:
                sym.append(_probe_accuracy(np.stack([s, s], axis=1), roles[sel], cols["episode"][sel]))
                anti.append(_probe_accuracy(np.stack([a, -a], axis=1), roles[sel], cols["episode"][sel]))
                diff.append(_probe_accuracy(np.stack([d, -d], axis=1), roles[sel], cols["episode"][sel]))
            except ValueError as err:
                raise ValueError(
                    f"{task} in {st.path}: {err}; give a held-out store with at least 2 + 2 episodes per family "
                    "(biroad collect --val-episodes 2 or more), or leave the family out (--tasks)"
                ) from err
        probes[task] = {
            "symmetric": float(np.mean(sym)),
            "antisymmetric": float(np.mean(anti)),
            "difference": float(np.mean(diff)),
        }
    info = _run_info(str(checkpoint))
    return BranchAnalysis(
        checkpoint=info["checkpoint"],
        method=str(info["method"]),
        composition=str(info["composition"]),
        store=str(st.path),
        rows=len(cols["task_id"]),
        modules=list(modules),
        alpha=alpha,
        alpha_per_module=per_module,
        probes=probes,
        probe_mean={k: float(np.mean([p[k] for p in probes.values()])) for k in PROBES},
        train_seed=int(info["seed"]),
        step=None if info["step"] is None else int(info["step"]),
    )


def branch_tables(analyses: list[BranchAnalysis]) -> str:
    """The supplementary's two tables in Markdown: activation ratios per configuration, task-averaged probe
    accuracies (with each family's), one column group per analysed checkpoint (its composition)."""
    names = [_column(a, analyses) for a in analyses]
    head = "| Configuration | " + " | ".join(f"{n} α_A | {n} α_S" for n in names) + " |"
    lines = [head, "|---|" + "---|" * (2 * len(analyses))]
    for cfg, label in zip(ROLE_CONFIGS, ("Base-role", "Role-reversed"), strict=True):
        cells = " | ".join(f"{a.alpha[cfg]['alpha_a']:.3f} | {a.alpha[cfg]['alpha_s']:.3f}" for a in analyses)
        lines.append(f"| {label} | {cells} |")
    lines += ["", "| Probe (role of each arm, held-out episodes) | " + " | ".join(names) + " |"]
    lines.append("|---|" + "---|" * len(analyses))
    for kind, label in _PROBE_LABELS.items():
        lines.append(f"| {label}, task average | " + " | ".join(
            f"{100 * a.probe_mean[kind]:.1f}%" if kind in a.probe_mean else "–" for a in analyses) + " |")  # fmt: skip
    tasks = list(dict.fromkeys(t for a in analyses for t in a.probes))
    for task in tasks:
        cells = " | ".join(
            " / ".join(f"{100 * a.probes[task][k]:.1f}%" if k in a.probes[task] else "–" for k in PROBES)
            if task in a.probes
            else "–"
            for a in analyses
        )
        lines.append(f"| {task} (anti / sym / input diff.) | {cells} |")
    return "\n".join(lines)


def _column(a: BranchAnalysis, analyses: list[BranchAnalysis]) -> str:
    """A column's name: the composition, with as much more as tells it from the others (the method, the training
    seed, the checkpoint's step), so that two checkpoints of one method and composition get two names."""
    comp = a.composition.replace("_", ":")
    same = [b for b in analyses if b.composition == a.composition]
    if len(same) == 1:
        return comp
    name = f"{a.method}, {comp}"
    same = [b for b in same if b.method == a.method]
    if len({b.train_seed for b in same}) > 1:
        name += f", seed {a.train_seed}"
        same = [b for b in same if b.train_seed == a.train_seed]
    if len(same) > 1 and a.step is not None:
        name += f", step {a.step:,}"
    return name
