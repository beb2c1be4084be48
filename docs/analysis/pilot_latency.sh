#!/bin/bash
# Frame-to-command latency of drive pilot per net: a 60 s built-in run replayed at 30 Hz (cameras only), loopback.
# Usage: bash docs/analysis/pilot_latency.sh   (THREADS=2 NETS="fcn frfcn" to vary)
RUN=${RUN:-$(ls -d ~/.cache/drive/default-v3/*.mcap | head -1)}   # drive synth --builtin default builds it
D=${DRIVE:-target/release/drive}
for net in ${NETS:-fcn squeezefcn frfcn nvidia}; do
  $D --threads ${THREADS:-1} pilot --checkpoint models/$net --domain 11 --dds-interface lo --json > ${OUT:-out}/lat-$net.json 2> ${OUT:-out}/lat-$net.err &
  P=$!
  sleep 1
  $D replay "$RUN" --domain 11 --dds-interface lo --topics /camera/left/image_raw/compressed,/camera/right/image_raw/compressed 2>/dev/null
  sleep 1
  kill -INT $P; wait $P
  tail -1 ${OUT:-out}/lat-$net.err
done
