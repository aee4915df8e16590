"""Closed-loop runs: :func:`arccm.simulate` (:mod:`.simulate`, on the loop of
:mod:`.engine`), what a run writes (:mod:`.outputs`, :mod:`.figures`) and Monte Carlo
campaigns on Dask (:mod:`.campaign`, :mod:`.campaign_folder`)."""

from .results import Run, SimulationResult

__all__ = ["Run", "SimulationResult"]
