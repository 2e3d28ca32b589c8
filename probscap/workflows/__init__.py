"""Workflows: config and names become plugin objects, core runs on them, and every file is written here.

``reconstruct``, ``sample``, ``simulate``, ``demo`` and ``build-model`` are the
jobs behind the command line; :mod:`probscap.workflows.reports` writes result
folders, maps and pictures, :mod:`probscap.workflows.studies` the evaluation
tables, uncertainty calibration, landmark reliability and calibration reports.
"""
