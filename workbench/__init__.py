"""workbench: identification and adaptive control of the LOPES knee joint.

Data flows one way: record -> FRF -> model -> controller -> simulation -> report.
Lower layers never import ``report``, ``experiments`` or ``cli``; only ``report``
imports matplotlib.

Module map
----------
params       physical parameters (SI, frozen dataclasses), presets, reduction to 2nd order
plant        4th- and 2nd-order python-control models, conditioning, balancing, freqresp
friction     implicit Coulomb/stiction step (no chattering), sliding-friction law
sim          batched discrete simulator (exact ZOH, fractional delay, friction, sensors),
             the one-sample Controller protocol, open-loop controllers
signals      multisines (random/Schroeder phase, full/odd/random-odd grid), PRBS, references
data         experiment records: CSV + JSON sidecar, validation with one-line errors
matfile      MATLAB .mat records (the EMPS files, generic signal variables) read into the same Record
synth        synthetic knee records and the built-in datasets (``workbench dataset``)
ident/       identification: frf, arx, sopdt, physical, idim, free_decay, narx, emps, identify, validate, study, report_data
control/     baseline control: lqg, lqg_kf, pid, analysis, robustness, retune, study
online/      online estimation: rls, iv, monitor, sopdt, physical, track (``workbench track``), study, studies, report_data
adaptive/    adaptive layer: laws, mrac, self_tuning, supervisor, faults, scenarios, study, report_data
kernel       the closed loop compiled with numba (report LQG, lqg_kf, PID, the MRAS layers under their
             supervisor), equal to ``sim``
controllers  the one controller registry: name -> controller designed on a knee's parameters
sweep        Monte-Carlo sweeps: scenario ranges (TOML/JSON), chunks, one CSV row per scenario (``workbench sweep``)
executors    the sweep's executors: local, processes, dask
report       Markdown reports, figures, results.json, reports/index.md
experiments  discovery and running of ``experiments/*.py``
cli          the ``workbench`` command
errors       user-facing errors (one line; exit code 2 from the CLI)
files        atomic writes, the no-overwrite rule, JSON conversion

Conventions
-----------
Arguments: ``t`` (s), ``u`` input, ``y`` output, ``dt_s``/``fs_hz``, ``params``; units
in names (``delay_s``, ``stiffness_nm_per_rad``). Options are keyword-only. Results are
frozen dataclasses. Batched arrays carry the scenario on axis 0 and time on axis 1.
"""

__version__ = "0.1.0"
