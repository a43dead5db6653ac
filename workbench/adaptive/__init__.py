"""The adaptive layer.

laws         MIT, normalised MIT and Lyapunov rules as one-sample updates; robustness modifications
mrac         textbook MRAS controllers and the knee's MRAS layer (MIT; discrete Lyapunov) on lqg_kf's observer
self_tuning  the self-tuning LQG (indirect adaptation from the online estimator)
supervisor   safety supervisor: sensor checks, bumpless fallback, torque and rate limits
faults       injected LVDT faults for tests
scenarios    the changed-plant scenarios of adaptive-vs-lqg (the controllers: workbench.controllers)
study        the adaptive-vs-fixed study: tuning apart from evaluation, CIs, paired verdicts, certificate
report_data  what the adaptive-vs-lqg report states: protocol facts, tallies against a baseline, time courses
"""

# The entry points, importable from here (``from workbench.adaptive import ...``); each module
# is imported on first use (workbench._lazy), so importing the package stays cheap.
from .._lazy import attach as _attach

__getattr__, __dir__, __all__ = _attach(__name__, {
    'laws': ('Robustness', 'mit_rate', 'lyapunov_rate', 'integrate'),
    'mrac': ('MitFeedforwardGain', 'FirstOrderMrac', 'KneeMrac'),
    'self_tuning': ('SelfTuningLqg', 'SelfTuningLqgPerScenario'),
    'supervisor': ('Supervisor', 'Intervention'),
    'study': ('StudyConfig', 'StudyResult', 'run_study'),
    'report_data': ('protocol_facts', 'tuning_best', 'stability_summary', 'against_baseline', 'time_course'),
})
