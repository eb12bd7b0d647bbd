"""The ECU's filterpy import (:mod:`hil_suspension.ecu.kalman`): no scipy.stats at import, the filter's
likelihood still right (against scipy.stats' own multivariate normal), the real filterpy.stats after."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def test_the_kalman_filter_import_leaves_scipy_stats_out_and_the_likelihood_right():
    code = textwrap.dedent("""
        import sys
        import numpy as np
        from hil_suspension.ecu.kalman import KalmanFilter
        assert "scipy.stats" not in sys.modules, "scipy.stats imported"
        assert "filterpy.stats" not in sys.modules, "the stand-in stayed"
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x = np.array([0.1, -0.2]); kf.F = np.array([[1.0, 0.01], [0.0, 1.0]]); kf.H = np.array([[1.0, 0.5]])
        kf.P = np.diag([0.3, 0.2]); kf.R = np.array([[0.05]]); kf.Q = np.eye(2) * 1e-3
        kf.predict(); kf.update(np.array([0.4]))
        from scipy.stats import multivariate_normal
        ref = multivariate_normal.logpdf(kf.y.ravel(), np.zeros(1), kf.S)
        assert abs(kf.log_likelihood - ref) < 1e-12, (kf.log_likelihood, ref)
        import filterpy.stats
        assert type(filterpy.stats).__name__ == "module" and hasattr(filterpy.stats, "gaussian")
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_an_earlier_plain_filterpy_import_is_left_as_it_is():
    code = textwrap.dedent("""
        import sys
        import filterpy.kalman
        from hil_suspension.ecu.kalman import KalmanFilter
        assert KalmanFilter is filterpy.kalman.KalmanFilter
        assert type(sys.modules["filterpy.stats"]).__name__ == "module"
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
