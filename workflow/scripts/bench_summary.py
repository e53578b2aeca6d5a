"""Snakemake adapter: print and write the benchmark summary (Markdown)."""

from umbrella.pipeline.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from pathlib import Path

    from umbrella.bench.report import summary_markdown
    from umbrella.study.meshio import atomic_path

    text = summary_markdown(snakemake.input, snakemake.params.targets)  # noqa: F821
    with atomic_path(snakemake.output[0]) as tmp:  # noqa: F821
        Path(tmp).write_text(text)
    log(text)
    print(text, flush=True)
