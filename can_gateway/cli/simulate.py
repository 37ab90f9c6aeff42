"""`can-gateway simulate`: simulated Y cycles as a candump bus log and a truth CSV (and a plot)."""

from __future__ import annotations

import argparse

HELP = "Simulate wheel-loader Y cycles: DIR/bus.log (candump -L), DIR/truth.csv, optionally DIR/signals.png."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from can_gateway.sim.driver import DRIVER_PROFILES
    from can_gateway.sim.machine import MATERIALS, SITES

    parser.add_argument(
        "--out", required=True, metavar="DIR", help="output directory (created if missing)"
    )
    parser.add_argument("--cycles", type=int, default=10, help="number of Y cycles (default 10)")
    parser.add_argument(
        "--seed", type=int, default=0, help="random seed; same seed, same bytes (default 0)"
    )
    parser.add_argument(
        "--driver",
        action="extend",
        nargs="+",
        choices=DRIVER_PROFILES,
        metavar="NAME",
        help=f"driver profile(s), rotated per session ({', '.join(DRIVER_PROFILES)}); default: all, rotated",
    )
    parser.add_argument(
        "--material", choices=sorted(MATERIALS), help="heap material; default mixed"
    )
    parser.add_argument(
        "--site", choices=sorted(SITES), help="site surface (rolling resistance); default mixed"
    )
    parser.add_argument(
        "--distance",
        type=float,
        metavar="M",
        help="heap-truck distance in m (4-60); default varied",
    )
    parser.add_argument(
        "--angle", type=float, metavar="DEG", help="Y angle in degrees (10-120); default varied"
    )
    parser.add_argument(
        "--label-noise",
        type=float,
        default=0.0,
        metavar="P",
        help="share of samples mislabelled on purpose",
    )
    parser.add_argument(
        "--channel", default="can0", help="channel name written into the log (default can0)"
    )
    parser.add_argument(
        "--plot", action="store_true", help="also write DIR/signals.png (needs matplotlib)"
    )
    parser.add_argument(
        "--config",
        help="settings TOML with a [mapping]: write bus.log in that integrator layout",
    )


def run(args: argparse.Namespace) -> int:
    import importlib
    import time
    from pathlib import Path
    from types import ModuleType

    from can_gateway.cli import CliError
    from can_gateway.sim import simulate, write_bus_log, write_truth_csv

    if args.cycles < 1 or args.cycles > 100_000:
        raise CliError(f"--cycles must be within 1..100000, got {args.cycles}")
    plot: ModuleType | None = None
    if args.plot:  # fail before the work, not after it
        try:
            plot = importlib.import_module("can_gateway.sim.plot")
        except ModuleNotFoundError as exc:
            raise CliError(
                f"--plot needs matplotlib ({exc.name} is missing): pip install 'can-gateway[plot]'"
            ) from None
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"cannot create {out}: {exc.strerror}") from None
    started = time.perf_counter()
    try:
        result = simulate(
            args.cycles,
            args.seed,
            drivers=args.driver,
            material=args.material,
            site=args.site,
            distance_m=args.distance,
            angle_deg=args.angle,
            label_noise=args.label_noise,
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    simulated = time.perf_counter() - started
    mapped = None
    if args.config:  # an integrator's layout (can_gateway.mapping), same machine values
        from can_gateway.config import ConfigError, load_settings
        from can_gateway.mapping import MappedCodec, MappingError

        try:
            settings = load_settings(args.config)
            if settings.mapping is None:
                raise CliError(f"{args.config}: no [mapping] section")
            mapped = MappedCodec(settings.mapping, settings.gateway.dbc)
        except (ConfigError, MappingError) as exc:
            raise CliError(str(exc)) from None
    try:
        if mapped is not None:
            from can_gateway.sim.mapped_log import write_mapped_log

            frames = write_mapped_log(
                result, mapped, out / "bus.log", channel=args.channel, seed=args.seed
            )
        else:
            frames = write_bus_log(result, out / "bus.log", channel=args.channel, seed=args.seed)
        write_truth_csv(result, out / "truth.csv")
    except OSError as exc:
        raise CliError(f"cannot write into {out}: {exc.strerror}") from None
    if plot is not None:
        plot.plot_signals(result, out / "signals.png")
    shares = result.phase_shares(clean=False)
    drivers = sorted({c.driver for c in result.cycles_info})
    print(
        f"simulated {args.cycles} cycles, {len(result.t)} samples, {result.duration_s:.1f} s "
        f"({result.duration_s / max(simulated, 1e-9):.0f}x real time), drivers: {', '.join(drivers)}"
    )
    print(
        "phase shares: "
        + ", ".join(f"{name} {share * 100:.1f} %" for name, share in shares.items())
        + (f" (label noise {args.label_noise * 100:.1f} %)" if args.label_noise else "")
    )
    print(
        f"wrote {out / 'bus.log'} ({frames} frames), {out / 'truth.csv'}"
        + (f", {out / 'signals.png'}" if args.plot else "")
    )
    print(f"total {time.perf_counter() - started:.1f} s")
    return 0
