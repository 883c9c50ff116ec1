"""The figures of docs/make.sh draw what they are given, and write whole files only."""

import matplotlib.image as mpimg
import numpy as np
import pandas as pd

from uavbs.tools.figures import learning_curves, summary_bars


def _metrics() -> pd.DataFrame:
    rows = []
    for exp in ("navigator-a", "navigator-b"):
        for radio in ("high-rise", "suburban"):
            for seed in range(3):
                for it in range(1, 31):
                    rows.append(
                        {
                            "experiment": exp,
                            "radio": radio,
                            "trial_id": f"t{seed}_{radio}",
                            "iteration": it,
                            "env_steps": it * 10_000,
                            "delta_r": 0.5 + 0.01 * it + 0.01 * seed,
                        }
                    )
    return pd.DataFrame(rows)


def _summary() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "policy": ["trained (navigator-a/t0)", "hover (high-rise, r1)", "hover (suburban, r1)"],
            "radio": ["high-rise", "high-rise", "suburban"],
            "delta_r": [0.8, 0.47, 0.52],
        }
    )


def test_learning_curves_and_bars_write_a_picture_per_call(tmp_path):
    curves, bars = tmp_path / "curves.png", tmp_path / "bars.png"
    learning_curves(_metrics(), curves, references=_summary())
    summary_bars(_summary(), bars)
    for path in (curves, bars):
        image = mpimg.imread(path)
        assert image.shape[0] > 100 and image.shape[1] > 2 * image.shape[0]  # two radio panels
        assert np.ptp(image[..., :3]) > 0.5  # something drawn, not a blank canvas
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bars.png", "curves.png"]  # no temp files
