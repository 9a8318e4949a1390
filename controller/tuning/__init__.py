"""NOMAD (MADS) tuning of the controllers, Section 4 (41)-(43), and its evaluators.

Public entry points: :func:`controller.tuning.tuner.tune`,
:func:`controller.tuning.sweep.sweep`, the search spaces in
:mod:`controller.tuning.space`, the parameter files in
:mod:`controller.tuning.paramfile` and the CLI parsers in
:mod:`controller.tuning.cli`. See ``docs/tuning.md``.
"""
