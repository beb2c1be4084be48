#!/bin/bash
# 10-minute soak: drive pilot (F-RFCN) beside drive sim --ros; the pilot's resident memory every 30 s.
D=${DRIVE:-target/release/drive}
$D pilot --checkpoint models/frfcn --domain 23 --dds-interface lo > ${OUT:-out}/soak-pilot.out 2> ${OUT:-out}/soak-pilot.err &
P=$!
sleep 1
$D --threads 1 sim --ros --domain 23 --dds-interface lo --trials 1 --direction ccw --seconds 600 --no-baselines --json > ${OUT:-out}/soak-sim.json 2> ${OUT:-out}/soak-sim.err &
S=$!
for i in $(seq 0 20); do echo "$((i*30)) s: $(grep VmRSS /proc/$P/status)"; sleep 30; done
wait $S
kill -INT $P; wait $P
tail -1 ${OUT:-out}/soak-pilot.err
