#!/bin/bash
# Closed loop across DDS (drive sim --ros beside drive pilot) against in-process drive sim, same trials.
D=${DRIVE:-target/release/drive}
for net in fcn frfcn; do
  $D pilot --checkpoint models/$net --domain 21 --dds-interface lo --json > ${OUT:-out}/rosloop-pilot-$net.json 2> ${OUT:-out}/rosloop-pilot-$net.err &
  P=$!
  sleep 1
  $D --threads 1 sim --ros --domain 21 --dds-interface lo --trials 2 --direction both --conditions day,night --seconds 60 --no-baselines --json > ${OUT:-out}/rosloop-$net.json 2> ${OUT:-out}/rosloop-$net.err
  kill -INT $P; wait $P
  $D sim --checkpoint models/$net --trials 2 --direction both --conditions day,night --seconds 60 --no-baselines --json > ${OUT:-out}/inproc-$net.json 2> /dev/null
done
echo done
