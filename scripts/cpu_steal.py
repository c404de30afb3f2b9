"""The share of this VM's CPU time its hypervisor gave to other guests ("steal", /proc/stat)
while a command ran. On a shared host it moves timings 2-3x within an hour; the bench
scripts record it beside every run so that a table says how quiet its machine was."""
import statistics
import subprocess


def _times():
    """(steal, total) jiffies of all CPUs, or None where /proc/stat cannot be read."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def run(cmd, **kwargs):
    """subprocess.run(cmd, **kwargs) and the steal share during it (None if unknown)."""
    before = _times()
    out = subprocess.run(cmd, **kwargs)
    after = _times()
    steal = None
    if before and after and after[1] > before[1]:
        steal = (after[0] - before[0]) / (after[1] - before[1])
    return out, steal


def summary(steals):
    """One line for a table's header, from the runs' steal shares."""
    steals = [s for s in steals if s is not None]
    if not steals:
        return "CPU steal: not available"
    return (f"CPU steal during the runs (time the host gave other guests): median "
            f"{100 * statistics.median(steals):.0f}%, max {100 * max(steals):.0f}%")
