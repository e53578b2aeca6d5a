"""Snakemake adapter: print and write the benchmark summary (Markdown)."""

from umbrella.jobs import open_log

with open_log(snakemake.log[0]) as log:  # noqa: F821
    from umbrella.bench import summary_markdown, write_text_atomic

    text = summary_markdown(snakemake.input, snakemake.params.targets)  # noqa: F821
    write_text_atomic(snakemake.output[0], text)  # noqa: F821
    log(text)
    print(text, flush=True)
