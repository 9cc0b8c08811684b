import time, threading, numpy as np, psutil, sys
import _common
from hidem import scenes
import hidem.view as hv
import hidem.view.live as live
import view as bv
n=int(sys.argv[1]); steps=int(sys.argv[2])
sim=scenes.dense_box(n); sim.run(steps=50, progress=False)
view=hv.serve(sim, every=100, port=bv.free_port(), verbose=False)
pg=bv.page(view.url, 1e6); view.wait_for_page(60)
sim.run(steps=100, progress=False)
proc=psutil.Process()
def threads():
    return {t.id: t.user_time+t.system_time for t in proc.threads()}
names={}
for k in range(8):
    kind=["without","with","with_poll1s"][k%3] if k<6 else "with"
    if kind=="without": view.detach()
    else:
        view.attach()
    live.POLL_SECONDS = 1.0 if kind=="with_poll1s" else 0.15
    t0=threads(); c=time.process_time(); w=time.perf_counter()
    sim.run(steps=steps, progress=False)
    c=time.process_time()-c; t1=threads()
    d={tid: t1[tid]-t0.get(tid,0) for tid in t1}
    top=sorted(d.values(), reverse=True)[:4]
    print(f"{kind:12s} cpu {c:.3f} wall {time.perf_counter()-w:.3f} threads {[round(x,3) for x in top]} obs every {view._observer.every}", flush=True)
view.close(); pg.terminate()
