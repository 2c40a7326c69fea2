import sys,h5py,numpy as np
d=0.002; V=np.sqrt(9.81*d); tau=np.sqrt(d/9.81)
for p in sys.argv[1:]:
    f=h5py.File(p); P=f['particles/grains/position/value'][:]/d; U=f['particles/grains/velocity/value'][:]/V
    W=f['particles/grains/angular_velocity/value'][:]*tau; R=f['particles/grains/radius'][:]/d
    ok=np.isfinite(P[...,0])
    # per frame surface per 1d column, depth of each grain below its column's surface
    xb=np.arange(0,30.01,1.0)
    dep=[];vx=[];om=[];xs=[]
    for k in range(len(P)):
        p=P[k][ok[k]]; u=U[k][ok[k]]; w=W[k][ok[k]]; r=R[ok[k]]
        ib=np.digitize(p[:,0],xb)-1; good=(ib>=0)&(ib<30)
        top=np.full(30,np.nan)
        for j in range(30):
            m=ib==j
            if m.any(): top[j]=np.max(p[m,1]+r[m])
        dd=np.full(len(p),np.nan); dd[good]=top[ib[good]]-p[good,1]
        sel=good&(p[:,0]>10)&(p[:,0]<24)
        dep.append(dd[sel]); vx.append(-u[sel,0]); om.append(w[sel]); xs.append(p[sel,0])
    dep=np.concatenate(dep); vx=np.concatenate(vx); om=np.concatenate(om)
    bins=np.arange(0,13,1.0)
    out=[]; spin=[]
    for a,b in zip(bins[:-1],bins[1:]):
        m=(dep>=a)&(dep<b)
        out.append(np.mean(vx[m]) if m.sum()>20 else np.nan); spin.append(np.mean(om[m]) if m.sum()>20 else np.nan)
    out=np.array(out); spin=np.array(spin)
    # shear rate from the depth profile: dvx/d(depth); vorticity/2 = 0.5*dvx/dz  (vx<0 flow toward -x)
    gam=-np.gradient(out,1.0)   # d(-vx)/dz  with z=-depth
    print(p.split('/work/')[-1])
    print('   <-vx>(depth 0..12 d):',' '.join(f'{v:.3f}' for v in out))
    print('   <omega>/(0.5 d(-vx)/dz):',' '.join(f'{s/(0.5*g):.2f}' if abs(g)>0.02 else 'nan' for s,g in zip(spin,gam)))
