#!/usr/bin/env bash
# Regenerates the figures and reports in docs/ from what the repository holds (runs/ and the
# committed evaluation summaries); the one command that writes into docs/.
set -euo pipefail
cd "$(dirname "$0")/.."
uavbs report runs/reward runs/radio --finished-only --out docs/paper
# the README's headline figure: the paper's agents and a belief navigator (seed 0 of each) beside
# the references, 20 held-out episodes in high-rise
uavbs evaluate runs/reward runs/navigator-calibrated --trial seed=0_ --episodes 20 \
  --out docs/navigator/seed0-high-rise
# the navigators trained with the cluster anywhere, over 10 placements training never saw
uavbs evaluate runs/navigator-anywhere-mode --placements 10 --episodes 10 --seed 20000 \
  --out docs/navigator/anywhere
# the heading navigators at 20 M steps, on the same placements
uavbs evaluate runs/navigator-anywhere-heading-long --placements 10 --episodes 10 --seed 20000 \
  --out docs/navigator/anywhere-heading
# the clip navigators at 20 M steps, on the same placements
uavbs evaluate runs/navigator-anywhere-clip --placements 10 --episodes 10 --seed 20000 \
  --out docs/navigator/anywhere-clip
# the clip navigators on batches of N = 30 000, the same 20 M steps, on the same placements
uavbs evaluate runs/navigator-anywhere-clip-batch30k --placements 10 --episodes 10 --seed 20000 \
  --out docs/navigator/anywhere-clip-batch30k
# the recurrent navigators (plain, with distance shaping, with the auxiliary task, the critic
# change alone, an LSTM with the auxiliary task), on the same placements
recurrent=(runs/navigator-recurrent runs/navigator-recurrent-shaped runs/navigator-recurrent-aux
  runs/navigator-recurrent-critic runs/navigator-recurrent-lstm)
uavbs evaluate "${recurrent[@]}" --placements 10 --episodes 10 --seed 20000 \
  --out docs/navigator/recurrent
# what their states hold of the cluster's offset: a linear probe on 100 episodes, scored on 100
uavbs probe "${recurrent[@]}" --out docs/navigator/recurrent/probe.csv
# the learned histogram filter's three trials (its auxiliary settings one by one), the same way
histogram=(runs/carried/mse-only/navigator-recurrent-histogram
  runs/carried/cell-owned/navigator-recurrent-histogram runs/navigator-recurrent-histogram)
uavbs evaluate "${histogram[@]}" --placements 10 --episodes 10 --seed 20000 \
  --out docs/navigator/histogram
uavbs probe "${histogram[@]}" --out docs/navigator/histogram/probe.csv
# their learned posteriors flown by the Bayes filter policy's controller, not by their trunks
uavbs evaluate "${histogram[@]}" --placements 10 --episodes 10 --seed 20000 --steer mode \
  --out docs/navigator/histogram-steered
# the histogram filter whose trunk also reads its posterior's mode (seeds 0 and 1), both ways
uavbs evaluate runs/navigator-recurrent-histogram-mode --placements 10 --episodes 10 --seed 20000 \
  --out docs/navigator/histogram-mode
uavbs probe runs/navigator-recurrent-histogram-mode --out docs/navigator/histogram-mode/probe.csv
uavbs evaluate runs/navigator-recurrent-histogram-mode --placements 10 --episodes 10 --seed 20000 \
  --steer mode --out docs/navigator/histogram-mode-steered
python - <<'PY'
from pathlib import Path

import pandas as pd

from uavbs.tools.figures import learning_curves, summary_bars
from uavbs.tools.report import load

summary = pd.read_csv("docs/navigator/all/summary.csv")
summary_bars(summary, Path("docs/navigator/bars.png"))
# the exported navigators' training curves, the references of the fixed cluster beside them
metrics, _ = load(sorted(str(p) for p in Path("runs").glob("navigator-*")))
learning_curves(metrics, Path("docs/navigator/curves.png"), references=summary)
# the recurrent navigators' training curves beside the held-out references
recurrent, _ = load(
    [f"runs/navigator-recurrent{s}" for s in ("", "-shaped", "-aux", "-critic", "-lstm")]
)
held_out = pd.read_csv("docs/navigator/recurrent/summary.csv", dtype={"placement": str})
held_out = held_out[held_out.placement == "all"]  # over the 10 placements, not one of them
learning_curves(recurrent, Path("docs/navigator/recurrent/curves.png"), references=held_out)
PY
