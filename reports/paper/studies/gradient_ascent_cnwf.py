"""studies/gradient_ascent.py on the shipped CNWF with MC dropout (the paper's CNWF-BALD), with
S = 8 source draws x T = 4 field draws per posterior (the demo's; 16 x 8 costs 4x more on two
CPU cores). Run: infotaxis-bench run reports/paper/studies/gradient_ascent_cnwf.py
--executor processes --out runs/paper/gradient_ascent-cnwf.nc
"""

from pathlib import Path

from infotaxis_bench.studies import load_study

_ROOT = Path(__file__).resolve().parents[3]
study = load_study(_ROOT / "studies" / "gradient_ascent.py", surrogate="cnwf").replace(
    n_source=8, n_field=4
)
