"""Benchmarks: each module runs as ``python -m drake_inhand.evaluation.benchmarks.NAME``,
prints its tables and writes JSON with ``--json``."""

import argparse


def command_parser(module: str, doc: str) -> argparse.ArgumentParser:
    """The argument parser of ``python -m MODULE``, described by the first line of ``doc``
    (the module's docstring)."""
    return argparse.ArgumentParser(prog=f"python -m {module}",
                                   description=doc.splitlines()[0])
