"""Baseline controllers and their analysis.

lqg         the report's LQG (continuous design: lqr/lqe as python-control computes them) and its 1 kHz
            implementation with explicit delay handling; LVDT-only or fused with the encoder
lqg_kf      the report's LQR on an exact discrete Kalman filter (ZOH model, the LVDT's noise) with the delay predictor
pid         PID with filtered derivative, setpoint weights, back-calculation anti-windup; SIMC tuning with an Ms bound
analysis    closed-loop response with the exact delay, bandwidth, margins, sensitivity peaks
robustness  tracking metrics on the nonlinear knee and the bisection search for parameter borders
retune      identify the changed plant and redesign with the same weights
study       the baseline-control studies the experiments compose: robustness maps, the LQG design study,
            parameter variation, the spring change, model reduction (frozen results)
"""

# The entry points, importable from here (``from workbench.control import ...``); each module
# is imported on first use (workbench._lazy), so importing the package stays cheap.
from .._lazy import attach as _attach

__getattr__, __dir__, __all__ = _attach(__name__, {
    'lqg': ('LqgDesign', 'lqg_design', 'report_lqg', 'fused_lqg', 'LqgController'),
    'lqg_kf': ('KalmanDesign', 'kalman_design', 'KalmanLqgController', 'BatchedKalmanLqg'),
    'pid': ('PidGains', 'pid_simc', 'PidController', 'pid_ss', 'max_sensitivity'),
    'analysis': ('LoopAnalysis', 'analyse_loop', 'bandwidth_hz', 'closed_loop_stable'),
    'robustness': ('TrackingMetrics', 'tracking_metrics', 'loop_stable', 'Border', 'find_borders'),
    'retune': ('Retune',),
    'study': ('RobustnessMap', 'robustness_map', 'LqgStudy', 'lqg_study', 'ParameterVariation', 'parameter_variation',
              'SpringChange', 'spring_change', 'ModelReduction', 'model_reduction'),
})
