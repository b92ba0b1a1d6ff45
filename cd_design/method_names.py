"""
Names of the design methods and DK design models, importable without python-control.

The controller node validates design files against these; the methods themselves
(:mod:`cd_design.methods`, :mod:`cd_design.dk`) load python-control and slycot on first use.
"""

__all__ = ['DEFAULT_TAU_P_S', 'DESIGN_METHODS', 'DESIGN_MODELS', 'FULL_ORDER_METHODS',
           'IMC_DESIGN_METHODS']

#: IMC designs (seed section 5.3): one lambda, a PI or PID mode controller.
IMC_DESIGN_METHODS = ('imc_pi', 'imc_pid')
#: Full-order designs (seed sections 5.2 and 5.4).
FULL_ORDER_METHODS = ('dk_full_order', 'full_block')
#: Every method of :func:`cd_design.design.compute_design`.
DESIGN_METHODS = IMC_DESIGN_METHODS + FULL_ORDER_METHODS
#: tau_p of w_P when the user gives none: section 5.4 uses 8 min for full-block uncertainty.
DEFAULT_TAU_P_S = {'full_block': 480.0}
#: The plant the DK-iteration designs on: the seed's 3rd-order Pade delay or the sampled plant.
DESIGN_MODELS = ('pade', 'sampled')
