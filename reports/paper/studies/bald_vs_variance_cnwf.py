"""studies/bald_vs_variance.py on the shipped CNWF with MC dropout (the paper's CNWF-BALD), with
S = 8 source draws x T = 4 field draws per posterior (the demo's; 16 x 8 costs 4x more on two
CPU cores). Run: infotaxis-bench run reports/paper/studies/bald_vs_variance_cnwf.py
--executor processes --out runs/paper/bald_vs_variance-cnwf.nc
"""

from pathlib import Path

from infotaxis_bench.studies import load_study

_ROOT = Path(__file__).resolve().parents[3]
study = load_study(_ROOT / "studies" / "bald_vs_variance.py", surrogate="cnwf").replace(
    n_source=8, n_field=4
)
