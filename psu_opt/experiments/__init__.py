"""YAML-configured experiments: ``psu-opt run EXPERIMENT --out DIR``."""

from psu_opt.experiments.runner import run_experiment

__all__ = ["run_experiment"]
