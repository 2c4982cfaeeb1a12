"""Discrete controllers (PID, FPID, LFC, FLFC) and the reference generator; no FMI."""
