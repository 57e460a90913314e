"""The tank ring of 6 units (the four-tank plant's units closed into a ring, `plants.TankRing`)
under the schemes of `hdmpc scale`, on the benchmark's set-point schedule compressed to 60
samples: J per unit, its gap to the centralized MPC over the same estimators and terminal
weight, time per sample and floats per agent. `hdmpc scale --units 2,10,100,1000` is the same at
larger sizes.
Run: python examples/tank_ring.py
"""

from hdmpc.benchmarks.scale import RingExperiment, ScaleResult, run_ring

if __name__ == "__main__":
    experiment = RingExperiment(units=6, samples=60)
    names = ("centralized-regulation", "decentralized", "sd-dmpc-kf", "serial", "admm", "cooperative-game")
    result = ScaleResult([run_ring(name, experiment) for name in names], [], {})
    print(result.table())
