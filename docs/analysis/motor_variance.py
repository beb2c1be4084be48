"""Where the motor command's variance comes from, measured on recordings.

For a folder of runs (default: the built-in large set in the cache), over
the driving frames (/car/mode 1) of every run:

- light: the variance of the lighting conditions' mean motor (the condition
  is in each run's file name, as `drive synth` writes it);
- curvature: the share explained by the road ahead, by a least-squares fit
  per condition of the motor on the sharpest path curvature over the next
  1, 2 and 3 m the car drove (and their squares): |yaw rate| / speed from
  /imu/data and /car/wheel_speed, the yaw rate averaged over 0.5 s. The
  expert reads the curvature of the road in sight, which the car's own
  path follows, so this is a lower bound of the road's share;
- runs: what is left of each run's mean after that (what a per-run speed
  that the frames do not show would add);
- the rest: within-run noise (the expert's slow speed wander and jitter,
  and whatever the fit misses).

Shares are of the total variance over all driving frames.

    python docs/analysis/motor_variance.py [FOLDER]

Needs: pip install mcap mcap-ros2-support numpy
"""
import glob, os, sys
import numpy as np
from mcap_ros2.decoder import DecoderFactory
from mcap.reader import make_reader

AHEAD_M = (1.0, 2.0, 3.0)  # look-ahead distances tried as features (night sees ~1.7 m, day ~3 m)
SMOOTH = 15  # frames (0.5 s) of yaw rate averaged: the steering wobble is not the road's curve

folder = sys.argv[1] if len(sys.argv) > 1 else os.path.expanduser('~/.cache/drive/large-v3')
runs = []
for f in sorted(glob.glob(os.path.join(folder, '*.mcap'))):
    cond = next((c for c in ('day', 'dusk', 'night', 'flashlight') if f'-{c}-' in os.path.basename(f)), 'unknown')
    r = make_reader(open(f, 'rb'), decoder_factories=[DecoderFactory()])
    series = {'/car/motor': [], '/car/mode': [], '/car/wheel_speed': [], '/imu/data': []}
    for _, ch, msg, m in r.iter_decoded_messages(topics=list(series)):
        v = m.angular_velocity.z if ch.topic == '/imu/data' else m.data
        series[ch.topic].append((msg.log_time, v))
    n = min(len(v) for v in series.values())
    motor, mode, speed, yaw = (np.array([x[1] for x in series[t][:n]], dtype=np.float64) for t in series)
    # Path curvature from the car's own motion, then the sharpest over the next d metres.
    kappa = np.abs(np.convolve(yaw, np.ones(SMOOTH) / SMOOTH, mode='same')) / np.maximum(speed, 0.05)
    dist = np.concatenate([[0.0], np.cumsum(speed[:-1] / 30.0)])
    feats = []
    for d in AHEAD_M:
        end = np.searchsorted(dist, dist + d)
        feats.append(np.array([kappa[i:max(e, i + 1)].max() for i, e in enumerate(end)]))
    keep = (mode == 1) & (np.arange(n) + 90 < n)  # driving, with the road ahead recorded
    runs.append((os.path.basename(f), cond, motor[keep], np.stack([x[keep] for x in feats], 1)))
    print(f'{runs[-1][0]:32s} {cond:6s} mean motor {motor[keep].mean():6.2f} sd {motor[keep].std():5.2f}', flush=True)

allm = np.concatenate([r[2] for r in runs])
total = allm.var()
mu = allm.mean()
conds = sorted({r[1] for r in runs})
light = curve = runs_between = resid = 0.0
for c in conds:
    rs = [r for r in runs if r[1] == c]
    m = np.concatenate([r[2] for r in rs])
    light += len(m) * (m.mean() - mu) ** 2
    # The road ahead, fitted per condition over all its frames (tracks differ in how curvy they are).
    X = np.concatenate([r[3] for r in rs])
    X = np.concatenate([X, X ** 2], 1)
    X = X - X.mean(0)
    coef, *_ = np.linalg.lstsq(X, m - m.mean(), rcond=None)
    fit = X @ coef
    curve += (fit ** 2).sum()
    res = m - m.mean() - fit
    # What is left: a run's own level (a speed no frame shows), then the within-run rest.
    k = 0
    for r in rs:
        e = res[k:k + len(r[2])]
        k += len(r[2])
        runs_between += len(e) * e.mean() ** 2
        resid += ((e - e.mean()) ** 2).sum()
N = len(allm)
print(f'\n{len(runs)} runs, {N} driving frames; motor mean {mu:.2f}, sd {np.sqrt(total):.2f} (0..99 scale)')
for name, v in [('light (between conditions)', light / N), ('curvature of the road ahead', curve / N),
                ('runs (what is left of a run mean)', runs_between / N), ('rest (within-run noise)', resid / N)]:
    print(f'  {name:32s} {v:7.3f}  {100 * v / total:5.1f}%')
for c in conds:
    m = np.concatenate([r[2] for r in runs if r[1] == c])
    print(f'  {c:6s} mean motor {m.mean():6.2f} over {sum(1 for r in runs if r[1] == c)} runs')
