"""The FMI layer: one base slave for all project FMUs, one short module per FMU, the builder."""
