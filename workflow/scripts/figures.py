"""Snakemake adapter: draw one figure panel (``params.panel``) as PNG and PDF."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # noqa: F821
from umbrella.jobs import open_log  # noqa: E402

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.plots import render_panel

    smk = snakemake  # noqa: F821
    inputs = {k: v for k, v in smk.input.items()}
    render_panel(smk.params.panel, inputs, dict(smk.params.items()), smk.output.png,
                 smk.output.pdf, log=log)
