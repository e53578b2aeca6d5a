"""One relaxation job, as one object: what it reads, writes and is asked with (issue 30).

:class:`RelaxJob` is what :func:`umbrella.pipeline.jobs.relax_job` runs: the run's
:class:`umbrella.study.run.RunSpec` (:meth:`RelaxJob.spec`, what the refinement study and the
benchmarks relax too) with the files it reads and writes.  It is made

* from a relaxation command line (:meth:`RelaxJob.from_row`: the row file names the run,
  its mesh, positions file and log follow from the templates of :mod:`umbrella.study.paths`,
  exactly as in the rules) -- by the rule's command and the warm worker
  (:mod:`umbrella.pipeline.relax_cli`) and by each member of a batch job
  (:func:`umbrella.pipeline.relax_cli.run_batch`);
* from a ``snakemake``-like object (:meth:`RelaxJob.of`: ``input.points``, ``output.row``,
  ``params.scene`` ...), for callers that still hold one.

It is frozen: staging the outputs under other names is :meth:`staged`, a new object.
This module imports only the standard library and :mod:`umbrella.study.paths` (the relaxation
command's client imports it before it knows whether a worker will do the work).
"""

from __future__ import annotations

import dataclasses
import json
import os

from umbrella.study import paths

#: what a relaxation is asked with (the rule's ``params.job`` JSON object)
PARAM_KEYS = ("scene", "relax", "metrics", "config_hash")


def staged_name(path, tag):
    """Where a job writes the output ``path`` before it is renamed into place."""
    head, name = os.path.split(path)
    return os.path.join(head, f".{name}.{tag}.tmp")


@dataclasses.dataclass(frozen=True)
class RelaxJob:
    """A relaxation: the run ``key`` (the seven wildcards, as strings), its files and settings."""

    key: dict
    points: str          # the cut mesh's points file (the other parts beside it)
    row: str
    positions: str
    log: str | None      # the run's own log (None: the caller logs elsewhere)
    scene: dict
    relax: dict
    metrics: dict
    config_hash: str
    frames: str | None = None  # the relaxation path (trajectory scenes)
    benchmark: str | None = None  # the job's benchmark TSV (written by the command, not Snakemake)

    @classmethod
    def from_row(cls, row, params, frames=None):
        """The job that writes the run file ``row``; ``params``: the settings (a dict or its JSON)
        with :data:`PARAM_KEYS`; ``frames``: where the relaxation path goes (or None).
        A malformed argument is a ValueError naming it."""
        if isinstance(params, str):
            try:
                params = json.loads(params)
            except ValueError as err:
                raise ValueError(f"PARAMS_JSON is not JSON: {err}") from None
        try:
            settings = {k: params[k] for k in PARAM_KEYS}
        except (KeyError, TypeError) as err:
            raise ValueError(f"PARAMS_JSON must be a JSON object with {', '.join(PARAM_KEYS)}: "
                             f"{type(err).__name__} {err}") from None
        key, kind = paths.parse_run_file(row)
        if kind != "row":
            raise ValueError(f"ROW must be a run's .row.parquet file, got {row}")
        root = row[: row.index(paths.run_file(key, "row"))]  # "" for the usual relative paths
        return cls(key=key, points=root + paths.mesh_files(key)["points"], row=row,
                   positions=root + paths.run_file(key, "positions"), log=root + paths.run_log_file(key),
                   frames=frames, benchmark=root + paths.run_benchmark_file(key), **settings)

    @classmethod
    def of(cls, smk):
        """The job a ``snakemake``-like object describes (``input.points``, ``output.row`` /
        ``positions`` [/ ``frames``], ``log[0]``, ``wildcards``, ``params.scene`` ...)."""
        wc = smk.wildcards
        key = {k: str(getattr(wc, k)) for k in ("scene", "cut", "angle", "mesh", "lambda0", "lambdaR", "p")}
        return cls(key=key, points=str(smk.input.points), row=str(smk.output.row),
                   positions=str(smk.output.positions),
                   log=str(smk.log[0]) if getattr(smk, "log", None) else None,
                   frames=str(smk.output.frames) if hasattr(smk.output, "frames") else None,
                   **{k: getattr(smk.params, k) for k in PARAM_KEYS})

    def spec(self):
        """What is relaxed: the :class:`umbrella.study.run.RunSpec` of the job's run (typed key)."""
        from umbrella.study.run import RunSpec  # numpy and the solver: not for the command's client

        return RunSpec.of_wildcards(self.key, self.scene, self.relax, self.metrics)

    def outputs(self):
        """``{kind: path}`` of what the job writes, the row last (it says the run is done)."""
        out = dict(positions=self.positions)
        if self.frames is not None:
            out["frames"] = self.frames
        out["row"] = self.row
        return out

    def staged(self, tag):
        """The same job writing each output to its :func:`staged_name`."""
        return dataclasses.replace(self, **{k: staged_name(v, tag) for k, v in self.outputs().items()})
