# Copyright 2026 tissue_force_ros maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

# Outside-style probe recordings (docs/diagnose.md, "Outside-style probe recordings"):
# simulate each with the CLI, then diagnose it as SPEC section 6 states.
# Run from the repository: bash bench/probe_recordings.sh [OUT_DIR]   (about 45 min on 2 cores)
set -euo pipefail
TF="${TF:-.venv/bin/tissue-force}"
OUT="${1:-probe_out}"
mkdir -p "$OUT"
cat > "$OUT/lay_4.yaml" <<'YAML'
rate_hz: 200
accel: 0.05
approach: 0.003
insertions:
  - {speed: '0.8 mm/s', depth: '38 mm', hold: 4.0, retract_speed: '3 mm/s', pause: 0.5}
  - {speed: '1.6 mm/s', depth: '38 mm', hold: 4.0, retract_speed: '3 mm/s', pause: 0.5}
  - {speed: '3 mm/s', depth: '38 mm', hold: 4.0, retract_speed: '3 mm/s', pause: 0.5}
repeats: 1
YAML
cat > "$OUT/tp_8.yaml" <<'YAML'
rate_hz: 200
accel: 0.05
approach: 0.002
insertions:
  - {speed: '70 mm/min', depth: '20 mm', hold: 1.5, retract_speed: '500 mm/min', pause: 0.5}
  - {speed: '150 mm/min', depth: '20 mm', hold: 2.0, retract_speed: '500 mm/min', pause: 0.5}
  - {speed: '300 mm/min', depth: '20 mm', hold: 1.0, retract_speed: '500 mm/min', pause: 0.5}
  - {speed: '500 mm/min', depth: '20 mm', hold: 3.0, retract_speed: '500 mm/min', pause: 0.5}
repeats: 2
YAML
L="--params L2-L3-R --motion $OUT/lay_4.yaml --noise 0.08 --stiffness-cv 0.04 --fracture-cv 0.01"
S="--params sheep_cof_2019 --motion $OUT/tp_8.yaml --stiffness-cv 0.03 --fracture-cv 0.01 --noise 1"
lay() { $TF simulate $L --out "$OUT/$1.mcap" --seed "$2" "${@:3}"; }
tp() { $TF simulate $S --out "$OUT/$1.mcap" --seed "$2" "${@:3}"; }
lay d01 2101
lay d02 2102 --effect slow_relaxation=K2=1500,tau2=3.0
lay d03 2103 --effect sensor_bias_drift=b0=0.2,b1=-0.003
lay d04 2104 --effect contact_offset=x0=8e-4
lay d05 2105 --effect tool_compliance=k_t=2e5
lay d06 2106 --effect tissue_motion=A=1.5e-4,f=0.2
lay d07 2107 --effect secondary_fracture=dF=1.0,w=1e-3,x2=0.026
lay d08 2108 --effect shaft_friction=c_f=30
lay d09 2109 --effect sensor_delay=delay=0.03
lay d10 2110 --effect slow_relaxation=K2=1500,tau2=3.0 --effect contact_offset=x0=8e-4
tp e01 3101 --effect tissue_motion=A=1e-4,f=0.5
tp e02 3102 --rate 500 --effect tissue_motion=A=4e-4,f=0.15
# short recordings (the four speeds once) with tissue motion, one bag (f01) and
# three (f01-f03 diagnosed together as f123): named by the last-resort scan
# of the motion frequency (docs/diagnose.md, known limits)
sed 's/^repeats: 2$/repeats: 1/' "$OUT/tp_8.yaml" > "$OUT/tp_4.yaml"
for i in 1 2 3; do
  $TF simulate ${S/tp_8/tp_4} --out "$OUT/f0$i.mcap" --seed 320$i --effect tissue_motion=A=2.5e-4,f=0.25
done
verdict() {   # the verdict and the named effects (confidence) of a diagnosis JSON
  python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print(d['verdict'], [(f['effect'], round(f['confidence'], 2)) for f in d['findings']])" "$1"
}
for p in d01 d02 d03 d04 d05 d06 d07 d08 d09 d10 e01 e02; do
  model=layered; [[ $p == e* ]] && model=three_phase
  $TF diagnose "$OUT/$p.mcap" --model $model --json "$OUT/$p.json" --report "$OUT/${p}_rep" --quiet
  echo "$p: $(verdict "$OUT/$p.json")"
done
$TF diagnose "$OUT/f01.mcap" --model three_phase --json "$OUT/f01.json" --quiet
$TF diagnose "$OUT"/f0{1,2,3}.mcap --model three_phase --json "$OUT/f123.json" --quiet
for p in f01 f123; do
  echo "$p: $(verdict "$OUT/$p.json")"
done
