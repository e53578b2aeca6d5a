"""What Snakemake's jobs and rules call: job parameters, the relaxation command and its warm
worker, rule helpers, the one module that reads Snakemake's internals.  Imports the layers below."""
