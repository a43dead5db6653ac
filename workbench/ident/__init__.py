"""Identification from experiment records.

frf       non-parametric FRF: periodic (averaged over periods, noise variance) and H1/Welch, with coherence
arx       ARX least squares and IV, order/delay selection, prefilter, simulation fit, residual tests
narx      polynomial NARX through sysidentpy's FROLS, free-run simulation
sopdt     continuous second-order-plus-delay model from the FRF, refined in the time domain
physical  physical parameters: SOPDT -> mass/damping/stiffness/gain, with intervals
idim      inverse dynamics (IDIM-LS, cross-test) and the input-delay search (IDIM-IV, simulation error)
free_decay Coulomb and viscous friction from a pendulum's free decay
emps      the EMPS benchmark's closed loop (validation of identified models on real data)
identify  one call from a record to a flat summary (the ``workbench identify`` command)
validate  a saved model simulated free-run on another record (the ``workbench validate`` command)
study     the identification studies (EMPS, SOPDT/ARX with Monte Carlo, free-run validation) the experiments present
report_data  what the emps report states: parameter, sensitivity and validation tables, the friction characteristic
"""

# The entry points, importable from here (``from workbench.ident import ...``); each module
# is imported on first use (workbench._lazy), so importing the package stays cheap.
from .._lazy import attach as _attach

__getattr__, __dir__, __all__ = _attach(__name__, {
    'frf': ('Frf', 'frf_periodic', 'frf_welch', 'frf_from_record'),
    'arx': ('ArxModel', 'arx_iv', 'arx_select', 'ArxSelection', 'excited_band', 'prefilter_sos', 'fit_percent', 'residual_tests', 'ResidualTests'),
    'narx': ('NarxModel', 'fit_narx', 'simulate_narx'),
    'sopdt': ('SopdtFit', 'fit_sopdt', 'fit_sopdt_frf', 'simulate_sopdt', 'sopdt_discrete', 'sopdt_frequency_response'),
    'physical': ('PhysicalModel', 'physical_from_sopdt'),
    'idim': ('InverseDynamics', 'inverse_dynamics', 'DelaySearch', 'delay_search'),
    'free_decay': ('FreeDecayFit', 'free_decay_fit'),
    'emps': ('EmpsSimulation', 'simulate_emps_closed_loop'),
    'identify': ('Identification', 'identify_record'),
    'validate': ('Validation', 'simulate_model'),
    'study': ('EmpsStudy', 'emps_study', 'SopdtStudy', 'sopdt_study', 'SopdtMonteCarlo', 'sopdt_monte_carlo',
              'sopdt_amplitude', 'validate_models', 'validation_verdicts'),
})
