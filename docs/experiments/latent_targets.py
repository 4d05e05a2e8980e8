"""Would another training target or latent size order a run's unseen clips by size better?

Usage: python docs/experiments/latent_targets.py RUN [--aux W] [--latent L] [--seed S]
       [--threads N]

Retrains RUN's model on RUN's own split and inputs (its config, its tracks) in a loop of its
own that follows `gmvh train`'s recipe (Adam, lr 1e-3, batch 32, at most 60 epochs, stopping
10 epochs after the best validation loss; its batch order is drawn by torch.randperm, not by
gmvh train's sampler, so W = 0 reads near the run's own numbers, not to the digit), with two
changes to try:
- `--aux W`: a second head, a linear map from the latent to the force's relative
  high-frequency fluctuation (log of the std of the force minus its 31-sample running mean,
  over the mean force; standardized on the training clips), added to the loss with weight W.
  That fluctuation orders size at a Spearman of about 0.97 over the clips (size_cues.py) and
  needs no property label, only the force the model is trained on anyway.
- `--latent L`: a latent of L dimensions instead of the run's.
Then, as `gmvh embed` calibrates: the latents normalized on the seen-train clips, a ridge
regression (penalty 1e-2) from them to log size over the seen-train clips, applied to every
unseen clip. Prints one JSON line: the best epoch, the test and unseen force MSE, the unseen
clips' size Spearman (`clip_rho`, as `gmvh analyze`'s `unseen_size_rho_clips`), that of the
materials' means and each unseen material's mean estimate. An experiment, not a method of
gmvh: nothing it trains is written anywhere.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from scipy.ndimage import uniform_filter1d
from torch import nn

from gmvh_core.analysis.stats import ridge_fit, ridge_predict, spearman
from gmvh_core.catalog import load_catalog
from gmvh_core.learn.config import TrainConfig
from gmvh_core.learn.model import ForceModel
from gmvh_core.learn.norm import ForceNorm
from gmvh_core.learn.run import load_run
from gmvh_core.recording import load_dataset

SPLITS = ("train", "val", "test", "unseen")
WINDOW = 31  # force samples of the running mean (as size_cues.py)


def fluctuation(force: np.ndarray) -> np.ndarray:
    """Raw force [K, S] -> log relative high-frequency fluctuation [K]."""
    f = force.astype(np.float64)
    return np.log((f - uniform_filter1d(f, WINDOW, axis=1)).std(1) / np.abs(f.mean(1)))


def main(run_dir: str, aux: float, latent: int, seed: int) -> dict[str, object]:
    run = load_run(run_dir)
    catalog = load_catalog(load_dataset(run.cfg.data).catalog_path)
    split = json.loads((run.path / "split.json").read_text())
    ex = {k: run.examples(split[k]) for k in SPLITS}
    norm = ForceNorm.fit(run.cfg.force_norm, ex["train"].force)
    hf = {k: fluctuation(v.force) for k, v in ex.items()}
    mu, sd = hf["train"].mean(), hf["train"].std()
    dims = latent or run.cfg.latent_dim
    cfg = TrainConfig(**{**run.cfg.to_json(), "seed": seed, "latent_dim": dims})
    torch.manual_seed(seed)
    model, head = ForceModel(cfg), nn.Linear(cfg.latent_dim, 1)
    opt = torch.optim.Adam([*model.parameters(), *head.parameters()], lr=cfg.lr)
    t = {k: (torch.from_numpy(v.x), torch.from_numpy(norm.normalize(v.force)).float(),
             torch.from_numpy((hf[k] - mu) / sd).float()) for k, v in ex.items()}  # fmt: skip

    def losses(k: str, idx: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        x, y, a = t[k] if idx is None else (v[idx] for v in t[k])
        z = model.encoder(x)  # B l
        mse = nn.functional.mse_loss
        return mse(model.decoder(z), y), mse(head(z)[:, 0], a)

    gen = torch.Generator().manual_seed(seed)
    best, bad, best_epoch, state = float("inf"), 0, 0, {}
    for epoch in range(cfg.epochs):
        model.train()
        order = torch.randperm(len(t["train"][0]), generator=gen)
        for i in range(0, len(order), cfg.batch_size):
            opt.zero_grad()
            lf, la = losses("train", order[i : i + cfg.batch_size])
            (lf + aux * la).backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            val = sum(float(v) * w for v, w in zip(losses("val"), (1.0, aux), strict=True))
        if val < best:
            best, bad, best_epoch = val, 0, epoch + 1
            state = {k: v.clone() for k, v in model.state_dict().items()}
        elif (bad := bad + 1) >= cfg.patience:
            break
    model.load_state_dict(state)
    model.eval()
    with torch.no_grad():
        z = {k: model.encoder(t[k][0]).numpy().astype(np.float64) for k in SPLITS}
        mse = {k: float(losses(k)[0]) for k in ("test", "unseen")}
    m0, s0 = z["train"].mean(0), z["train"].std(0) + 1e-8
    log_size = {k: np.log([catalog.materials[m].size_mm for m in ex[k].materials]) for k in SPLITS}
    weights = ridge_fit((z["train"] - m0) / s0, log_size["train"], 1e-2)
    est = ridge_predict(weights, (z["unseen"] - m0) / s0)
    mats = np.array(ex["unseen"].materials)
    names = sorted(set(mats.tolist()))
    means = np.array([est[mats == m].mean() for m in names])
    by_material = {m: round(float(v), 2) for m, v in zip(names, means, strict=True)}
    truth = np.log([catalog.materials[m].size_mm for m in names])
    return {"aux": aux, "latent": cfg.latent_dim, "seed": seed, "best_epoch": best_epoch,
            "test_mse": round(mse["test"], 4), "unseen_mse": round(mse["unseen"], 4),
            "clip_rho": round(spearman(est, log_size["unseen"]), 3),
            "means_rho": round(spearman(means, truth), 3),
            "means": by_material}  # fmt: skip


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run")
    p.add_argument("--aux", type=float, default=0.0)
    p.add_argument("--latent", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    print(json.dumps(main(a.run, a.aux, a.latent, a.seed)))
