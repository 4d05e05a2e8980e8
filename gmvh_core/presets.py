"""Named presets of the whole job: simulate, track, train, evaluate, analyze, estimate."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from gmvh_core.errors import GmvhError

# clips per material that leave 2 training clips after the default 80/10/10 split (1 val, 1
# test): the fewest `gmvh embed` can calibrate on (the spread within a material needs 2)
MIN_CLIPS = 4
# what a study made before a setting existed (its pipeline.json without the key) was made with
# (motion_design: study_before's, which depends on motion_path)
STUDY_BEFORE: dict[str, Any] = {"inits": 1, "features": "pos", "motion_path": 0}
# the `gmvh reproduce` flag of each study setting a user gives (the others come with --preset)
STUDY_FLAGS = {
    "clips": "--clips",
    "sim_frames": "--frames",
    "seed": "--seed",
    "inits": "--inits",
    "features": "--features",
    "motion_path": "--motion-path",
    "motion_design": "--motion-design",
}


def study_before(made: dict[str, Any]) -> dict[str, Any]:
    """STUDY_BEFORE for a study's stored config `made`: its motion design as a run's is read
    (`arch_before`: the grid where it had a path, as made now where it had none)."""
    from gmvh_core.learn.config import arch_before

    return {**STUDY_BEFORE, "motion_design": arch_before(made)["motion_design"]}


MIN_BOOTSTRAP = 20  # `gmvh estimate`'s fewest bootstrap draws: fewer give no 5-95% interval
# (one draw gave [1.196, 1.196] around an estimate of 0.979)
BOOTSTRAP_DRAWS = 200  # `gmvh estimate`'s bootstrap draws unless told (the workbench's too)


@dataclass(frozen=True)
class PipelineConfig:
    """One end-to-end study. Stage presets name each area's own presets."""

    name: str  # preset name, recorded in the output
    seen: tuple[str, ...]  # materials split 80/10/10 into train/val/test
    unseen: tuple[str, ...]  # materials held out entirely (scored as unseen)
    extra: tuple[str, ...]  # extra materials only estimated (the beach sands: OOD check)
    clips: int  # clips per seen/unseen material
    extra_clips: int  # clips per extra material
    sim_preset: str  # gmvh_core.sim PRESETS key
    track_preset: str  # gmvh_core.tracking PRESETS key
    train_preset: str  # gmvh_core.learn PRESETS key
    sim_frames: int | None = None  # frames per clip (None: the sim preset's)
    controlled: tuple[str, ...] = ()  # materials of the controlled catalog, estimate only
    # (base / base_heavy / base_light differ only in density: can video or force tell them?)
    controlled_clips: int = 2  # clips per controlled material
    sweep: tuple[int, ...] = ()  # latent sizes of the validation-loss sweep (empty: skip)
    baselines: bool = True  # train IF, VF and classifier baselines in evaluate
    inits: int = 1  # trainings of IF, VF and the points in evaluate (`gmvh evaluate --inits`)
    features: str = "pos"  # the points model's tracks input (`gmvh train --features`)
    motion_path: int = 0  # the points model's motion path channels (`gmvh train --motion-path`)
    motion_design: str = "rows"  # how that path reads each step (`gmvh train --motion-design`)
    analyze_seeds: int = 3  # seeds of the controls in analyze
    lomo: bool = False  # leave-one-material-out evaluation in analyze
    lomo_clips: int = 10  # clips per material in the LOMO runs
    lomo_epochs: int = 10  # epochs of each LOMO run
    seed: int = 0  # base seed of everything
    workers: int = 2  # local processes for simulate and track
    executor: str = "process"  # simulate and track: local processes or a Ray cluster ("ray")

    def __post_init__(self) -> None:
        if isinstance(self.inits, bool) or not isinstance(self.inits, int) or self.inits < 1:
            raise GmvhError(None, f"inits must be an integer >= 1, not {self.inits!r}")
        if not self.baselines and self.inits > 1:  # (the CLI's --skip-baselines said so; a
            # script's preset trained each once without a word)
            raise GmvhError(None, f"inits={self.inits} trains the baselines {self.inits} times "
                            "each: not with baselines=False")  # fmt: skip
        from gmvh_core.learn.config import FEATURES

        if self.features not in FEATURES:
            raise GmvhError(None, f"features must be one of {', '.join(FEATURES)}, not "
                            f"{self.features!r}")  # fmt: skip
        mp = self.motion_path
        if isinstance(mp, bool) or not isinstance(mp, int) or mp < 0:
            raise GmvhError(None, f"motion_path must be an integer >= 0, not {mp!r}")
        from gmvh_core.learn.config import check_motion_design

        check_motion_design(mp, self.motion_design, None)
        if self.sim_frames is not None:  # (before a stage: the simulate stage's own refusal
            # came with the study's "stage command failed" line after it)
            from gmvh_core.sim.config import PRESETS as SIM_PRESETS

            if self.sim_preset in SIM_PRESETS:
                sim = SIM_PRESETS[self.sim_preset].with_(frames=self.sim_frames)
                sim.validate()
                self._check_trackable(sim)

    def _check_trackable(self, sim: Any) -> None:
        """GmvhError when the sim preset's clips at these frames hold a constant-speed phase
        shorter than the track preset's steps (a stride of one frame): `gmvh reproduce
        --frames 10` simulated three data sets, then every clip failed the track stage."""
        from gmvh_core.recording import phase_frame_span
        from gmvh_core.tracking.config import PRESETS as TRACK_PRESETS

        track = TRACK_PRESETS.get(self.track_preset)
        if track is None:
            return
        end_s = (sim.frames - 1) / sim.fps  # (a sim clip's phase, as sim.clip._meta writes it)
        first, stop = phase_frame_span(sim.ramp_s, end_s, sim.fps, sim.frames)
        n_phase = stop - first
        stride = track.frame_stride or 1
        if n_phase < track.steps * stride:
            raise GmvhError(None, f"--frames {sim.frames}: the clips' constant-speed phase holds "
                            f"{n_phase} frames (after the {sim.ramp_s:g} s start ramp), and the "
                            f"{self.track_preset!r} tracking preset needs {track.steps * stride} "
                            "(its steps): give more --frames")  # fmt: skip

    @property
    def materials(self) -> tuple[str, ...]:
        return self.seen + self.unseen


# Unseen materials span sizes 3.2..10 mm while density and friction do not rise with size among
# them, so a size rank correlation on them cannot be a density or friction one in disguise.
GM15_SEEN = (
    "millet",
    "cassia_seed",
    "coffee_bean",
    "sand",
    "inshell_peanut",
    "crushed_peanut",
    "cat_litter",
    "large_macaroni",
    "mung_bean",
    "glass_beads",
)
GM15_UNSEEN = ("rice", "black_pepper", "soybean", "sunflower_seed", "gravel")
BEACH = ("beach_far", "beach_middle", "beach_near")

PRESETS: dict[str, PipelineConfig] = {
    "tiny": PipelineConfig(
        name="tiny",
        seen=("millet", "coffee_bean", "crushed_peanut"),
        unseen=("soybean",),
        extra=("beach_far", "beach_near"),
        clips=5,
        extra_clips=1,
        sim_preset="tiny",
        controlled=("base", "base_heavy"),
        controlled_clips=1,
        track_preset="tiny",
        train_preset="tiny",
        sweep=(2, 4),
        analyze_seeds=2,
    ),
    "demo": PipelineConfig(
        name="demo",
        seen=("millet", "coffee_bean", "sand", "crushed_peanut", "large_macaroni", "cat_litter"),
        unseen=("rice", "soybean", "black_pepper"),
        extra=("beach_far", "beach_near"),
        clips=8,
        extra_clips=2,
        sim_preset="demo",
        track_preset="default",
        train_preset="demo",
        sweep=(2, 4, 8),
        analyze_seeds=3,
    ),
    "gm15": PipelineConfig(
        name="gm15",
        seen=GM15_SEEN,
        unseen=GM15_UNSEEN,
        extra=BEACH,
        clips=100,
        extra_clips=4,
        controlled=("base", "base_heavy", "base_light"),
        controlled_clips=4,
        sim_preset="gm15",
        track_preset="default",
        train_preset="gm15",
        sweep=(2, 3, 4, 5, 6, 8, 10, 20),
        analyze_seeds=3,
        lomo=True,
        lomo_clips=12,
        lomo_epochs=15,
    ),
}


def get_preset(name: str, **changes: Any) -> PipelineConfig:
    if name not in PRESETS:
        raise GmvhError(None, f"unknown preset {name!r} (choose from {', '.join(PRESETS)})")
    return replace(PRESETS[name], **changes)
