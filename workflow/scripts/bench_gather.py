"""Snakemake adapter: gather one benchmark study into its tables and figure.

``snakemake.params.study`` is 'accuracy', 'resolution', 'scaling' or 'cost'.
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # noqa: F821
from umbrella.jobs import open_log  # noqa: E402

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.bench import gather

    gather(snakemake.params.study, snakemake.input, snakemake.output, snakemake.params, log=log)  # noqa: F821
