"""``bayescal simulate``: a recording with known errors, and its truth."""

from __future__ import annotations

import os
import sys

from bayescal.errors import InputError
from bayescal.io.arrayfile import read_array
from bayescal.io.calibfile import write_calibration
from bayescal.io.outdir import check_outputs
from bayescal.io.recording import write_recording
from bayescal.simulate import ATTITUDES, simulate


def _memory_bytes():
    """Physical memory (bytes), or 64 GiB when the system does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 64 * 2**30


MAX_BYTES = _memory_bytes() // 2


def _vec3(text, what):
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"{what} must be three numbers x,y,z, got {text!r}") from None
    if len(v) != 3:
        raise InputError(f"{what} must be three numbers x,y,z, got {text!r}")
    return v


def add_arguments(p):
    """Add the verb's options (help style: what it is (unit; default: X))."""
    p.add_argument("--array", required=True, metavar="ARRAY.toml",
                   help="array TOML file: sensors, positions, site field (required)")
    p.add_argument("--n", type=int, default=3000, help="number of epochs (default: 3000)")
    p.add_argument("--noise-nT", type=float, default=1.0,
                   help="white noise sd per axis (nT; default: 1)")
    p.add_argument("--attitudes", choices=ATTITUDES, default="sphere",
                   help="how the array is turned (default: sphere)")
    p.add_argument("--seed", type=int, default=0, help="seed of everything random (default: 0)")
    p.add_argument("--rate-hz", type=float, default=10.0, help="sample rate (Hz; default: 10)")
    p.add_argument("--drift-nT", type=float, default=0.0,
                   help="amplitude of a drift of the total field; nonzero adds an F_ref column "
                        "(nT; default: 0)")
    p.add_argument("--spikes", type=float, default=0.0,
                   help="fraction of epochs with a spike (0..1; default: 0)")
    p.add_argument("--spike-nT", type=float, default=2000.0,
                   help="size of a spike on every axis (nT; default: 2000)")
    p.add_argument("--dipole-at", metavar="X,Y,Z",
                   help="position of a magnetic dipole (m, world frame; default: no dipole)")
    p.add_argument("--dipole-moment", metavar="MX,MY,MZ", default="0,0,100",
                   help="the dipole's moment (A m^2; default: 0,0,100)")
    p.add_argument("-o", "--output", required=True, metavar="REC.csv",
                   help="recording CSV to write (required)")
    p.add_argument("--truth", metavar="TRUTH.json",
                   help="truth JSON to write, in the calibration JSON's shape (default: none)")


def run(args):
    """Run the verb."""
    check_outputs({"-o": args.output, "--truth": args.truth}, {"--array": args.array})
    array = read_array(args.array)
    if args.n < 10:
        raise InputError(f"--n must be >= 10, got {args.n}")
    need = args.n * (len(array.sensors) * 3 + 2) * 8 * 12  # the arrays the simulator holds
    if need > MAX_BYTES:
        raise InputError(f"--n {args.n} needs about {need / 2**30:.3g} GiB of memory to simulate "
                         f"(limit {MAX_BYTES / 2**30:.3g} GiB): simulate fewer epochs")
    if args.noise_nT < 0:
        raise InputError("--noise-nT must be >= 0")
    if not 0 <= args.spikes < 0.5:
        raise InputError("--spikes must be a fraction in [0, 0.5)")
    dipole = None
    if args.dipole_at:
        dipole = {"position_m": _vec3(args.dipole_at, "--dipole-at"),
                  "moment_Am2": _vec3(args.dipole_moment, "--dipole-moment")}
    sim = simulate(array, n=args.n, noise_nT=args.noise_nT, attitudes=args.attitudes,
                   seed=args.seed, drift_nT=args.drift_nT, spikes=args.spikes,
                   spike_nT=args.spike_nT, dipole=dipole, sample_rate_hz=args.rate_hz)
    write_recording(sim.recording, args.output)
    if args.truth:
        write_calibration(sim.truth, args.truth)
    print(f"wrote {args.output} ({args.n} epochs, {len(array.sensors)} sensors)", file=sys.stderr)
    return 0
