"""Analysing logs end to end: each log read block by block through stage 1 (``pieces``),
stage 2 beside it in one thread (``beside``), in one pass (``one_pass.analyse_log``)."""

from fdi_audit.analysis.one_pass import analyse_log, analyze, finish_segments, stage1_log
from fdi_audit.analysis.pieces import PieceStage1, stage1
from fdi_audit.analysis.results import AnalysisResult, LogResult
from fdi_audit.analysis.selectors import Selectors, read_logs

__all__ = ["AnalysisResult", "LogResult", "PieceStage1", "Selectors", "analyse_log", "analyze", "finish_segments",
           "read_logs", "stage1", "stage1_log"]
