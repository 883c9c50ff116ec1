#!/usr/bin/env bash
# Regenerates the figures and reports in docs/ from what the repository holds (runs/ and the
# committed evaluation summaries); the one command that writes into docs/.
set -euo pipefail
cd "$(dirname "$0")/.."
uavbs report runs/reward --finished-only --out docs/paper
python - <<'PY'
from pathlib import Path

import pandas as pd

from uavbs.tools.figures import summary_bars

summary_bars(pd.read_csv("docs/navigator/all/summary.csv"), Path("docs/navigator/bars.png"))
PY
