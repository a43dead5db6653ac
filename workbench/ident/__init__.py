"""Identification from experiment records.

frf       non-parametric FRF: periodic (averaged over periods, noise variance) and H1/Welch, with coherence
arx       ARX least squares and IV, order/delay selection, prefilter, simulation fit, residual tests
narx      polynomial NARX through sysidentpy's FROLS, free-run simulation
sopdt     continuous second-order-plus-delay model from the FRF, refined in the time domain
physical  physical parameters: SOPDT -> mass/damping/stiffness/gain; inverse dynamics; free-decay friction
emps      the EMPS benchmark's closed loop (validation of identified models on real data)
identify  one call from a record to a flat summary (the ``workbench identify`` command)
validate  a saved model simulated free-run on another record (the ``workbench validate`` command)
"""
