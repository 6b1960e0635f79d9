"""The README's bench example, with and without the drop-outs, for ekf, ekf-oracle and integrator."""
import gymnasium as gym

import agents
import phasing_env  # noqa: F401
from phasing_env import DisturbanceConfig
from phasing_env.disturbances.seeing import SeeingConfig

for dropouts in (False, True):
    extra = dict(dropout_rate_hz=2.0, dropout_duration_s=0.02, dropout_aperture="one") if dropouts else {}
    sky = DisturbanceConfig(seeing=SeeingConfig(r0_m=0.10, wind_speed_m_per_s=10.0, outer_scale_m=25.0),
                            ranges={"seeing_r0_m": (0.05, 0.20)}, **extra)
    bench = gym.make("Piston-v0", scenario=sky, frame_rate_hz=4000.0, photon_rate_per_s=1e8,
                     aberration_pool_size=1, sensor_errors={"layer_shifts_neurons": [[0, 0], [0, 1], [0, 0]]})
    measured = agents.calibrate(bench, seed=1)
    for name in ("ekf", "ekf-oracle", "integrator"):
        controller = agents.make(name, bench, calibration=measured)
        print("dropouts" if dropouts else "no dropouts", name, agents.evaluate(controller, bench, episodes=2, seed=0),
              flush=True)
