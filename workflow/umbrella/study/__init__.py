"""One run and the study around it: config, paths, table columns, metrics, the relaxation of a
run, the closure-law fit, exports, the refinement study.  Imports umbrella.model and umbrella.solve."""
