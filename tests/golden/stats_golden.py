#!/usr/bin/env python3
"""Golden values for vbpr's report statistics, computed with numpy (and scipy when present):
IQM (= scipy.stats.trim_mean(x, 0.25)), median, mean, and 95% percentile-bootstrap CIs
from resample indices written alongside, so Rust can replay the same resamples.

Usage: stats_golden.py OUT.json
"""
import json
import sys

import numpy as np


def trim_mean(x, cut=0.25):
    try:
        from scipy.stats import trim_mean as scipy_trim_mean
        return float(scipy_trim_mean(x, cut))
    except ImportError:  # the same definition as scipy's
        s = np.sort(x)
        k = int(cut * len(s))
        return float(s[k:len(s) - k].mean())


def main(out):
    rng = np.random.RandomState(99)
    cases = []
    for n in (6, 7, 12, 30):
        x = rng.gamma(2.0, 20.0, size=n)
        idx = rng.randint(0, n, size=(200, n))
        stats = {"iqm": trim_mean, "median": lambda v: float(np.median(v)), "mean": lambda v: float(np.mean(v))}
        case = dict(x=x.tolist(), indices=idx.tolist())
        for name, f in stats.items():
            boot = np.array([f(x[i]) for i in idx])
            case[name] = dict(value=f(x), lo=float(np.percentile(boot, 2.5)), hi=float(np.percentile(boot, 97.5)))
        cases.append(case)
    with open(out, "w") as f:
        json.dump(cases, f)


if __name__ == "__main__":
    main(sys.argv[1])
