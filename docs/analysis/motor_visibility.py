"""Is a run's cruise speed visible in its frames?

Per run of a folder of recordings (default: the built-in large set in the
cache): the mean /car/motor, the mean /car/wheel_speed, and the mean
absolute difference between consecutive left frames on the lower half of
the image (the ground), over one pair of frames a second. Then the
correlations across runs, overall and within each lighting condition.
Used for docs/eval.md, "Why the nets' motor barely beats the mean".

    python docs/analysis/motor_visibility.py [FOLDER]

Needs: pip install mcap mcap-ros2-support numpy pillow
"""
import glob, io, os, sys
import numpy as np
from PIL import Image
from mcap_ros2.decoder import DecoderFactory
from mcap.reader import make_reader

rows = []
folder = sys.argv[1] if len(sys.argv) > 1 else os.path.expanduser('~/.cache/drive/large-v1')
for f in sorted(glob.glob(os.path.join(folder, '*.mcap'))):
    r = make_reader(open(f, 'rb'), decoder_factories=[DecoderFactory()])
    motor, speed, prev, diffs = [], [], None, []
    n = 0
    for sch, ch, msg, m in r.iter_decoded_messages(topics=['/car/motor', '/car/wheel_speed', '/camera/left/image_raw/compressed']):
        if ch.topic == '/car/motor':
            motor.append(m.data)
        elif ch.topic == '/car/wheel_speed':
            speed.append(m.data)
        else:
            n += 1
            # frames 30k and 30k + 1 only: one pair a second (30 Hz)
            if n % 30 in (0, 1):
                img = np.asarray(Image.open(io.BytesIO(bytes(m.data))).convert('L'), dtype=np.float32)
                if n % 30 == 1 and prev is not None:
                    # lower half: the ground
                    h = img.shape[0] // 2
                    diffs.append(np.abs(img[h:] - prev[h:]).mean())
                prev = img
    rows.append((f.split('/')[-1], np.mean(motor), np.mean(speed), np.mean(diffs)))
    print(*rows[-1], flush=True)
a = np.array([r[1:] for r in rows])
print('corr(motor, wheel speed) %.3f' % np.corrcoef(a[:, 0], a[:, 1])[0, 1])
print('corr(motor, frame diff) %.3f' % np.corrcoef(a[:, 0], a[:, 2])[0, 1])
for cond in ['day', 'dusk', 'night']:
    idx = [i for i, r in enumerate(rows) if cond in r[0]]
    if len(idx) > 2:
        print(cond, 'corr(motor, frame diff) %.3f' % np.corrcoef(a[idx, 0], a[idx, 2])[0, 1], len(idx))
