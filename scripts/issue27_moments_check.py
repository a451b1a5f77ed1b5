"""Issue 27: per state coordinate, how fast the generated state changes against real people (role: the check
behind the moments-loss diagnosis in reports/issue27/session4.md F).

``python scripts/issue27_moments_check.py``: 16 test references x 2 seeds, 30 s of PyTorch generation per model
(the shipped SUHMo-RNN and runs/issue27/cand/twospeed-1989.safetensors, exported from
checkpoints-shared/twospeed-s1-snapshots/it001989.pt with ``python -m training.export``), every frame encoded
into the semantic state relative to its frame 0; prints the RMS per-frame change per coordinate as a ratio to
the train people (pieces > 4 s, each piece weighing the same), the geometric mean over all coordinates (what
the moments loss averages) and the landmark speed ratio (what the evaluation measures)."""
import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import numpy as np, torch
from training import export, models, state as S
from training import evaluate as EV
torch.set_num_threads(1)
real = EV.load_real(None, None)
fm = S.FaceModel.load()
def rms_change(seqs):   # list of (T,136) -> per-coordinate mean-square per-frame change (D,), pooled per piece equally
    acc=[]
    for x in seqs:
        s = fm.encode_seq(x[None])[0]
        acc.append(((s[1:]-s[:-1])**2).mean(0))
    return np.mean(acc,0)
def lm_speed(seqs):
    out=[]
    for x in seqs:
        p=x.reshape(len(x),68,2); iod=np.linalg.norm(p[:,36:42].mean(1)-p[:,42:48].mean(1),axis=-1)
        out.append((np.linalg.norm(np.diff(p,axis=0),axis=-1).mean(-1)/iod[:-1]).mean())
    return np.mean(out)
from training import data
nz=lambda p: data.normalise(p.landmarks, data.fit_norm(p.landmarks[0])).reshape(len(p),-1).astype(np.float64)
tr=[nz(p) for p in real.train if len(p)>100]
te=[nz(p) for p in real.test if len(p)>100]
refs=np.stack([p[0] for p in te[:16]])
rtr, rte = rms_change(tr), rms_change(te)
print('pieces train/test', len(tr), len(te), 'landmark speed train %.4f test %.4f' % (lm_speed(tr), lm_speed(te)))
for name,path in [('twoleak','assets/models/suhmo-rnn.safetensors'),('twospeed','runs/issue27/cand/twospeed-1989.safetensors')]:
    gen=export.load(path)
    g=models.generate(gen, np.repeat(refs,2,0), 750, None, 100).astype(np.float64)
    gs=[x for x in g]
    rg=rms_change(gs)
    rt=np.sqrt(rg/rtr); rs=np.sqrt(rg/rte)
    print(f"{name}: landmark speed {lm_speed(gs):.4f} (vs train {lm_speed(gs)/lm_speed(tr):.2f}x, test {lm_speed(gs)/lm_speed(te):.2f}x)")
    print('  per-coordinate RMS-change ratio vs train: pose x,y,logscale,roll', np.round(rt[:4],2), ' modes 1-8', np.round(rt[4:12],2), ' modes 9-24 median', np.round(np.median(rt[12:]),2))
    print('  geometric mean over all 28 (what the moments loss averages): %.2f; vs test pose' % np.exp(np.log(rt).mean()), np.round(rs[:4],2))
