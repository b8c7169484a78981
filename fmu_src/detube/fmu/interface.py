"""The FMU's variables: one table that the slave registers (value references follow its order) and that the build
uses to write units, descriptions and the model structure into modelDescription.xml.
"""
from dataclasses import dataclass

from ..params import VHB4910_TUBE, TubeDesign

MODEL_NAME = "DielectricTube"


@dataclass(frozen=True)
class Var:
    name: str
    type: str            # Real, Integer, Boolean, String
    causality: str       # parameter, input, output
    variability: str     # fixed, continuous, discrete
    unit: str = ""
    start: object = None
    description: str = ""


_D = TubeDesign()
#: default force: P = 2 pi mu B H, the paper's normalised force 1
DEFAULT_FORCE = _D.force_scale

PARAMETERS = [Var(k, "Real", "parameter", "fixed", p.unit if p.unit != "1" else "", p.value,
                  f"{p.description} ({p.source})") for k, p in VHB4910_TUBE.items()] + [
    Var("control", "Integer", "parameter", "fixed", "", 0,
        "0: voltage control (input voltage); 1: charge control (input charge_in)"),
    Var("nodes", "Integer", "parameter", "fixed", "", 0,
        "Chebyshev intervals of the solver; 0 chooses by L/B and refines as needed"),
]

#: depends on the parameters only (FMI 2.0 calculatedParameter: readable in Initialization Mode)
CALCULATED = [
    Var("elastomer_mass", "Real", "calculatedParameter", "fixed", "kg",
        description="mass of the membrane, density * 2 pi B L H"),
]

INPUTS = [
    Var("voltage", "Real", "input", "continuous", "V", 0.0, "voltage across the membrane (control = 0)"),
    Var("force", "Real", "input", "continuous", "N", DEFAULT_FORCE, "axial force pulling the rings apart (> 0)"),
    Var("charge_in", "Real", "input", "continuous", "C", 0.0, "electrode charge (control = 1)"),
    Var("open_circuit", "Boolean", "input", "discrete", "", False,
        "true: the FMU holds the charge it had when the circuit opened and solves for the voltage"),
]

OUTPUTS = [
    Var("stroke", "Real", "output", "continuous", "m",
        description="ring separation minus the rest separation at zero voltage under the start force"),
    Var("charge", "Real", "output", "continuous", "C", description="electrode charge Q"),
    Var("capacitance", "Real", "output", "continuous", "F", description="C = Q / V (defined at V = 0 too)"),
    Var("terminal_voltage", "Real", "output", "continuous", "V", description="voltage across the membrane, every mode"),
    Var("separation", "Real", "output", "continuous", "m", description="ring separation l"),
    Var("actuation_strain", "Real", "output", "continuous", "", description="l / L_pre - 1"),
    Var("max_field", "Real", "output", "continuous", "V/m", description="largest true electric field along the tube"),
    Var("ring_hoop_stress", "Real", "output", "continuous", "Pa", description="true hoop stress at the ring"),
    Var("compliance", "Real", "output", "continuous", "m/N",
        description="d separation / d force at the present electrical condition (voltage or charge held)"),
    Var("incremental_capacitance", "Real", "output", "continuous", "F", description="d charge / d voltage"),
    Var("free_energy", "Real", "output", "continuous", "J",
        description="free energy of the membrane: elastic energy + Q V / 2 (for energy balances)"),
    Var("resolution_error", "Real", "output", "continuous", "", description="estimated relative discretisation error"),
    Var("wrinkled", "Boolean", "output", "discrete",
        description="the membrane is wrinkled (past loss of tension, tension-field theory)"),
    Var("wrinkled_length", "Real", "output", "continuous", "m",
        description="reference length of the wrinkled part of the tube (0: taut; L: the whole tube)"),
    Var("tension_lost", "Boolean", "output", "discrete",
        description="the requested load is past loss of tension with no wrinkled equilibrium"),
    Var("snap_through", "Boolean", "output", "discrete", description="the requested voltage is past a snap-through"),
    Var("breakdown", "Boolean", "output", "discrete", description="the largest field reached the breakdown strength"),
    Var("solver_status", "Integer", "output", "discrete",
        description="0 ok; 1 a limit of the model was reached (outputs hold the last valid state); "
                    "2 invalid input; 3 solver failure"),
    Var("newton_iterations", "Integer", "output", "discrete", description="Newton iterations of the last solve"),
    Var("solver_message", "String", "output", "discrete",
        description="why the last evaluation failed, naming the value and the limit (empty when solver_status = 0)"),
]

VARIABLES = PARAMETERS + CALCULATED + INPUTS + OUTPUTS

#: fmi2GetDirectionalDerivative: these outputs with respect to these inputs (the FMU's loader asks the model for
#: this Jacobian through the hidden variables below)
DERIVATIVE_OUTPUTS = ("stroke", "separation", "actuation_strain", "charge", "capacitance", "terminal_voltage")
DERIVATIVE_INPUTS = ("voltage", "force", "charge_in")

#: Variables the slave registers after VARIABLES (their value references follow) for the C loader only; the build
#: leaves them out of modelDescription.xml. ``_call_status``: the fmi2Status of the slave's last call (0 OK,
#: 2 Discard, 3 Error), which pythonfmu cannot return itself (it reports every Python exception as fmi2Fatal);
#: ``_phase``: the loader's state-machine state, set by the loader before fmi2GetFMUstate so that it is saved with
#: the FMU state and read back after fmi2SetFMUstate; ``_jacobian_<i>``: the Jacobian above, row-major.
HIDDEN = [Var("_call_status", "Integer", "output", "discrete"), Var("_phase", "Integer", "input", "discrete")] + [
    Var(f"_jacobian_{k}", "Real", "output", "continuous")
    for k in range(len(DERIVATIVE_OUTPUTS) * len(DERIVATIVE_INPUTS))]
