"""The MEMS gyroscope (dissertation ch. 7): the loop with its rate estimator (``loop``) and the
tuning of the rate estimator (``tune``)."""

from .loop import DRIVE_AMPLITUDE as DRIVE_AMPLITUDE
from .loop import DRIVE_FREQUENCY as DRIVE_FREQUENCY
from .loop import GyroMetrics as GyroMetrics
from .loop import GyroNoise as GyroNoise
from .loop import GyroResult as GyroResult
from .loop import RateEstimator as RateEstimator
from .loop import dissertation_controller as dissertation_controller
from .loop import measure_psd as measure_psd
from .loop import simulate_gyro as simulate_gyro

__all__ = ["GyroNoise", "RateEstimator", "GyroMetrics", "GyroResult", "simulate_gyro",
           "dissertation_controller", "DRIVE_AMPLITUDE", "DRIVE_FREQUENCY", "measure_psd"]
