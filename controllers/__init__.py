"""Discrete controllers (PID, FPID, LFC, FLFC) and the reference generator; no FMI."""
from .base import CONTROLLER_INPUTS, ControllerParams, NominalPlantParams, SampledController
from .flfc import FLFC, FlfcParams
from .fpid import FpidParams, FuzzyPID
from .fuzzy import TABLE_FLFC, TABLE_FPID, FuzzyScheduler, RuleTable
from .lfc import LFC, LfcParams
from .pid import PID, PidParams
from .reference import Reference, ReferenceParams

__all__ = ["PID", "PidParams", "FuzzyPID", "FpidParams", "LFC", "LfcParams", "FLFC", "FlfcParams",
           "Reference", "ReferenceParams", "FuzzyScheduler", "RuleTable", "TABLE_FPID",
           "TABLE_FLFC", "CONTROLLER_INPUTS", "ControllerParams", "NominalPlantParams",
           "SampledController", "CONTROLLERS"]

CONTROLLERS = (PID, FuzzyPID, LFC, FLFC)
