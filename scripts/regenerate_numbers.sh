#!/bin/bash
# Reruns every command whose output the README quotes for the default sensor, one after the other (about an
# hour on the 2-core development machine): run it after shipping a new robust sensor, then read each
# runs/regenerate/NAME.txt into the README. The committed files (docs/compare.json, docs/reproduction,
# docs/sweeps/flux, docs/two_wavelength/coarse_robust.json, the policy, the golden trajectories) are rewritten
# in place. Set PREVIOUS_ROBUST to the previous robust file to also read it where the README compares the two.
# Set FROM to a step's name (the word after "==" in the log) to resume an interrupted run at that step.
SELF="$(cd "$(dirname "$0")" && pwd)/$(basename "$0")"
cd "$(dirname "$SELF")/.." && source .venv/bin/activate
if [ -n "$FROM" ] && ! grep -q "^ *run $FROM " "$SELF"; then echo "FROM=$FROM is not a step of $SELF" >&2; exit 2; fi
O=runs/regenerate; mkdir -p $O

run() {  # skips the steps before FROM; FROM is cleared at its step, so every later one runs
  name=$1; shift
  if [ -n "$FROM" ]; then [ "$name" = "$FROM" ] || { echo "== $name: skipped (FROM=$FROM)"; return; }; FROM=; fi
  echo "== $name: $*"; start=$(date +%s); "$@" > $O/$name.txt 2>&1; echo "   rc=$? $(( $(date +%s) - start )) s"
}
run golden python -m tests.phasing_env.golden
run ppo piston train-rl --timesteps 600000 --history-frames 32 --predictor-order 32 --eval-every 100000 --eval-episodes 2 --checkpoint-every 300000 --out runs/ppo --ship
run docs make docs
run randomised piston compare --controllers integrator,ekf,ppo --scenarios randomised --seed 50000
run insitu_pool1_design piston compare --controllers bang-bang,integrator,kalman --scenarios static,drift,vibration --aberration-pool-size 1
run insitu_pool1_insitu piston compare --controllers bang-bang,integrator,kalman --scenarios static,drift,vibration --aberration-pool-size 1 --calibration in-situ
run insitu_pool8_design piston compare --controllers bang-bang,integrator,kalman --scenarios static,drift,vibration
run insitu_pool8_insitu piston compare --controllers bang-bang,integrator,kalman --scenarios static,drift,vibration --calibration in-situ
run imo_still piston compare --controllers integrator,ekf-oracle --scenarios drift,vibration --aberration-pool-size 1
run imo_1x piston compare --controllers integrator,ekf-oracle --scenarios drift,vibration --aberration-pool-size 1 --image-motion '{"common_rms_neurons": 0.1, "differential_rms_neurons": 0.05, "time_s": 0.01}'
run imo_1x_insitu piston compare --controllers integrator,ekf-oracle --scenarios drift,vibration --aberration-pool-size 1 --calibration in-situ --image-motion '{"common_rms_neurons": 0.1, "differential_rms_neurons": 0.05, "time_s": 0.01}'
run imo_4x piston compare --controllers integrator,ekf-oracle --scenarios drift,vibration --aberration-pool-size 1 --image-motion '{"common_rms_neurons": 0.4, "differential_rms_neurons": 0.2, "time_s": 0.01}'
run seeing10k piston compare --controllers integrator,ekf-oracle,ppo --scenarios seeing --frame-rate 10000 --photon-rate 1e8
run seeing4k piston compare --controllers integrator,ekf-oracle,ppo --scenarios seeing --frame-rate 4000 --photon-rate 1e8
run fifth_insitu piston compare --controllers ekf-oracle --scenarios static,vibration --episodes 2 --aberration-pool-size 1 --sensor-errors '{"layer_shifts_neurons": [[0.2, 0], [0, 0], [0, 0]]}' --calibration in-situ
run fifth_design piston compare --controllers ekf-oracle --scenarios static,vibration --episodes 2 --aberration-pool-size 1 --sensor-errors '{"layer_shifts_neurons": [[0.2, 0], [0, 0], [0, 0]]}'
run fifth_pool8_insitu piston compare --controllers ekf-oracle --scenarios vibration --episodes 4 --sensor-errors '{"layer_shifts_neurons": [[0.2, 0], [0, 0], [0, 0]]}' --calibration in-situ
run fifth_pool8_design piston compare --controllers ekf-oracle --scenarios vibration --episodes 4 --sensor-errors '{"layer_shifts_neurons": [[0.2, 0], [0, 0], [0, 0]]}'
run bench_example python scripts/bench_example.py
run design_gains_aberrated piston evaluate-odnn --sensor robust --aberration-waves 0.05 --samples 1000 --seed 3
run coarse_robust piston compare --scenarios coarse --controllers integrator,ekf --controller-options '{"integrator": {"readout": "fit"}}' --episodes 200 --seed 2000 --json docs/two_wavelength/coarse_robust.json
run sac_train piston train-rl --algo sac --scenarios drift --flux 1e5 --eval-scenarios drift,static --timesteps 20000 --n-envs 4 --eval-every 5000 --checkpoint-every 0 --out runs/sac
run sac_compare piston compare --controllers integrator,sac --policy runs/sac --scenarios drift
run flux_sweep piston sweep compare --controllers bang-bang,integrator,kalman,ekf,ekf-oracle,ppo --scenarios drift,vibration --flux 1e3 1e4 1e5 1e6 1e7 --episodes 8 --num-cpus 2 --out docs/sweeps/flux --plot
run paper_compare piston compare --sensor paper-model --controllers ekf,ekf-oracle --json $O/paper_compare.json
run calibration_time env PISTON_CACHE_DIR=off python -c "import time, gymnasium as gym, phasing_env; t = time.perf_counter(); e = gym.make('Piston-v0'); e.reset(seed=0); print('first calibration', time.perf_counter() - t, 's')"
if [ -n "$PREVIOUS_ROBUST" ]; then
  run previous_m1_aberrated piston evaluate-odnn --sensor "$PREVIOUS_ROBUST" --subpixels 1 --seed 12 --aberration-waves 0.05 --samples 2000 --pistons-per-aberration 8
  run previous_m2_aberrated piston evaluate-odnn --sensor "$PREVIOUS_ROBUST" --seed 12 --aberration-waves 0.05 --samples 2000 --pistons-per-aberration 8
  run loop_floor python scripts/loop_floor.py --sensors "robust,$PREVIOUS_ROBUST" --controllers ekf,ekf-oracle --scenario vibration
fi
run reproduce piston reproduce --out docs/reproduction
echo ALL DONE
