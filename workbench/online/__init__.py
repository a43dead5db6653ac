"""Online (recursive) estimation while the robot runs, one sample per ``update()``.

rls       RLS with exponential, directional (Kulhavý) and trace-bounded forgetting, the
          Kalman random-walk variant; square-root covariance (Potter), banks of estimators
iv        recursive instrumental variables in information form for a bank of regressions
          (auxiliary-model instruments; batch-means sandwich covariance)
monitor   windowed information matrices and the excitation monitors (freeze when the
          data over the estimator's memory do not determine the parameters, relative to the noise)
sopdt     b0, a1, a0 and the delay of b0/(s² + a1 s + a0)·e^{−sτ}: exact ZOH difference
          equation mapped back, a bank over whole-sample delays, sub-sample delay from the
          taps; mapping to inertia, damping and stiffness
physical  recursive inverse dynamics M, Fv, Fc, K, offset with a state-variable filter, by RLS or IDIM-IV
track     running an estimator over a record as if online, CUSUM change detection
          (what ``workbench track`` prints)
study     bias and scatter against noise (SOPDT and inverse dynamics) against the Cramér–Rao bound
report_data  what the online-estimation and online-noise reports state: each section's table and the numbers its prose gives
studies   the online-estimation experiment's studies: spring change, forgetting schemes,
          operating motion, delay step, windup, EMPS online (the spring change and EMPS run shared with online-noise)
_kernels  the per-sample work of rls, iv and sopdt compiled with numba (``engine="compiled"``,
          the default; imported on first use, cached on disk; equal to the numpy reference)
"""

# The entry points, importable from here (``from workbench.online import ...``); each module
# is imported on first use (workbench._lazy), so importing the package stays cheap.
from .._lazy import attach as _attach

__getattr__, __dir__, __all__ = _attach(__name__, {
    'rls': ('Rls', 'RlsBank', 'KalmanRandomWalk'),
    'iv': ('BlockIv',),
    'monitor': ('ExcitationMonitor', 'InformationMonitor'),
    'sopdt': ('OnlineSopdt', 'BatchedOnlineSopdt', 'SopdtEstimate'),
    'physical': ('OnlinePhysical', 'PhysicalEstimate'),
    'track': ('Tracking', 'run_online', 'CusumDetector'),
    'study': ('NoiseSweep', 'noise_sweep', 'NoisyTracking', 'noisy_tracking'),
})
