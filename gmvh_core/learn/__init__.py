"""The visuo-haptic model: tracked grain motion -> drag force, its baselines and evaluation.

Run folder (`gmvh train --out RUN`):

    RUN/config.json        TrainConfig (absolute data/tracks paths, input shape, seed, ...)
    RUN/split.json         Split: clip keys `material/clip` of train/val/test/unseen
    RUN/provenance.json    package versions, git commit, command line
    RUN/history.json       per-epoch train/val loss and seconds; best epoch; finished flag
    RUN/checkpoints/       last.pt (every epoch) and best.pt (best validation loss): weights,
                           Adam state, loop state, the architecture fields and the force scale
    RUN/cache/             downsampled gray frames per clip (IF/VF/classifier inputs)
    RUN/metrics.json       `gmvh evaluate`: MSE per material, comparison, classifier, sweep
    RUN/report.md, RUN/figures/*.png
    RUN/ablations/<name>/  baselines and sweep runs, each a run folder of its own
    RUN/latents.csv, RUN/calibration.json, RUN/axis_pairs.json, RUN/track_basis.npz
                           `gmvh embed` (analysis/embed.py; the basis: analysis/trackpca.py)

API: `config.TrainConfig`/`PRESETS`, `data.make_split`/`featurize_tracks`/`load_examples`,
`train.train_run`/`EpochInfo`, `run.load_run` -> `TrainedRun` (`encode`, `predict`,
`normalize_force`, `featurize`, `examples`, `untrained`), `model.build_model`.
"""
