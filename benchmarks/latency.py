"""How late a command the paper's loop tolerates: the offline engine with the graph's real-time lateness.

    latency.py [--config config/paper_rbfln_hji.yaml]   # prints a table

In real time the sim holds the newest command it has (zero-order hold). Two ways a graph run
across processes makes that command late, each replayed here on the offline engine's own parts
(engine.ClosedLoop.command computes the step's command, the script chooses what the plant gets):
- every command `d` periods late, as when a controller falls behind and stays behind;
- a stall: for `n` periods no command arrives, and the sim holds the last one it had, or
  applies the safe torque once that command is `command_timeout` old (sim_node's watchdog).
A row says where the run stopped (the sim's own OutOfRange / PlantDiverged) or the force at
its end. The README's "Real-time mode" quotes this table.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import installed  # benchmarks/installed.py: this script's directory is on the path
from hybrid_force_control.config import load_scenario
from hybrid_force_control.engine import ClosedLoop, Scenario
from sim_node.simulator import PlantDiverged, SimNodeParams, safe_torque

ROOT = Path(__file__).resolve().parent.parent
DELAYS = (0, 1, 2, 3, 5, 10)  # periods
STALLS = ((0.002, 20), (0.002, 35), (0.002, 50), (0.1, 100), (0.5, 100), (1.3, 100))  # (start, s; periods)
TIMEOUT_PERIODS = 5  # the configs' command_timeout: 0.005 s at dt = 1 ms


def outcome(scenario: Scenario, applied) -> str:
    """Run the scenario with applied(k, tau, dq) -> the torque the plant gets at step k."""
    loop = ClosedLoop.of(scenario)
    try:
        for k in range(scenario.sim.steps):
            m, _, _, _, tau, _ = loop.command()
            loop.sim.advance(applied(k, tau, m.dq))
    except PlantDiverged as exc:
        return f"stops at {exc.t:.3f} s"
    return f"settles, f = {m.f[0]:.3f} N"


def delayed(d: int):
    queue = [(0.0, 0.0)] * d

    def applied(k, tau, dq):
        queue.append(tau)
        return queue.pop(0)
    return applied


def stalled(start: int, n: int, timeout: int | None):
    """No command from step start for n steps: the held one, or the safe torque after timeout steps."""
    held = [(0.0, 0.0)]

    def applied(k, tau, dq):
        if not start <= k < start + n:
            held[0] = tau
            return tau
        if timeout is not None and k - start >= timeout:
            return safe_torque(SimNodeParams(), dq)
        return held[0]
    return applied


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "config" / "paper_rbfln_hji.yaml"))
    args = parser.parse_args()
    installed.check()
    scenario = load_scenario(Path(args.config))
    dt = scenario.sim.dt
    print("| lateness | the run |\n|---|---|")
    for d in DELAYS:
        print(f"| every command {d} period(s) late | {outcome(scenario, delayed(d))} |")
    for t0, n in STALLS:
        start = round(t0 / dt)
        for timeout, how in ((None, "held"), (TIMEOUT_PERIODS, f"safe torque after {TIMEOUT_PERIODS}")):
            print(f"| no command for {n} periods from t = {t0:g} s, {how} | {outcome(scenario, stalled(start, n, timeout))} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
