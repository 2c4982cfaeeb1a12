"""The EhaPlant FMU: the plant core behind the project's one FMI layer."""
from ehaplant import Plant
from fmus.base import CoreSlave


class EhaPlantSlave(CoreSlave):
    """EHA plant (spec section 1) as an FMI 2.0 co-simulation slave."""

    core_class = Plant
    experiment = (0.0, 5.0, 1e-3, 1e-6)
    # pythonfmu 0.7's binary does not forward fmi2SetupExperiment's tolerance
    # to Python, so the integrator's tolerance is a parameter as well.
    extra_parameters = (("rtol", "1", "relative tolerance of the plant's integrator "
                         "(fmi2SetupExperiment's tolerance does not reach pythonfmu FMUs)", 1e-6),)

    def configure_core(self, core, extra):
        core.set_tolerance(extra["rtol"])
