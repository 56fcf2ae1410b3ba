"""Experiments: specs, registries and the functions that run them.

Every run is ``run_<thing>(spec, output)``: a frozen :class:`~rfwm.experiments.spec.Spec`
in, metrics out, artefacts written atomically under ``output``. The CLI, the sweep engine,
the tests and the benchmarks all call these; none calls the CLI.
"""
