"""``pneumaopt import``: a bench export (another logger's CSV layout) in as a pneumaopt log."""
from __future__ import annotations

from ..errors import ConfigError
from . import out_path


def _pair(text: str, flag: str) -> tuple[str, str]:
    if "=" not in text:
        raise ConfigError(f"{flag} {text!r}: expected KEY=VALUE, e.g. {flag} "
                          f"{'t=Time' if flag == '--column' else 't=ms'}.")
    key, value = text.split("=", 1)
    key, value = key.strip(), value.strip()
    if not key or not value:
        raise ConfigError(f"{flag} {text!r}: both KEY and VALUE must be given (KEY=VALUE).")
    return key, value


def add_arguments(p) -> None:
    p.description = (
        "Convert a bench export (a logger's CSV: its own column names, units, delimiter, decimal mark, "
        "preamble, jittered time stamps) into a pneumaopt log (see the README, Logs). The output is read back by the "
        "strict log reader before it replaces --out. Settings may come from --schema FILE.toml; flags "
        "override it.")
    p.add_argument("raw", metavar="RAW", help="the exported CSV file")
    p.add_argument("--out", required=True, metavar="LOG", help="the log to write (with --split-gaps: LOG_1.csv, ...)")
    p.add_argument("--column", action="append", default=[], metavar="KEY=SOURCE",
                   help="map a log column (t, mode, v1..v4, y, v, pa, pb, ps, y_ref) to a source column by its "
                        "exact name; repeatable (unmapped keys take the source column of their own name)")
    p.add_argument("--unit", action="append", default=[], metavar="KEY=UNIT",
                   help="unit of a source column: time s|ms|us, position m|mm|um, velocity m/s|mm/s, pressure "
                        "Pa|kPa|MPa|bar|psi absolute or Pa_g|kPa_g|MPa_g|bar_g|psi_g gauge (plus --p-atm)")
    p.add_argument("--delimiter", default=None, metavar="C", help="field separator: ',' (default), ';', 'tab', ...")
    p.add_argument("--decimal", default=None, metavar="C", help="decimal mark: '.' (default) or ','")
    p.add_argument("--header-row", type=int, default=None, metavar="N",
                   help="1-based line of the header row (default: the first line holding every mapped name)")
    p.add_argument("--p-atm", type=float, default=None, metavar="PA",
                   help="atmospheric pressure added to gauge readings [Pa] (default 101325)")
    p.add_argument("--resample", type=float, default=None, metavar="DT",
                   help="put the samples on a uniform grid of DT seconds (measurements linear, commands held)")
    p.add_argument("--split-gaps", action="store_true", default=None,
                   help="write one log per contiguous piece where the time stamps jump by more than 5 DT")
    p.add_argument("--locked", action="store_true", default=None, help="the piston was clamped (# locked: true)")
    p.add_argument("--pressure-cutoff", type=float, default=None, metavar="HZ",
                   help="the pressure sensors' low-pass [Hz] (# pressure_cutoff_hz, read by identify)")
    p.add_argument("--encoding", default=None, help="text encoding of the export (default utf-8; e.g. cp1252)")
    p.add_argument("--schema", default=None, metavar="FILE.toml", help="settings for a bench whose exports look alike")
    p.add_argument("--plant", default=None, help="check positions against this plant's stroke and pressures "
                                                 "against its supply (preset name or plant TOML)")


def run(args) -> int:
    from ..importer import ImportSettings, import_log, load_schema, write_import

    base = load_schema(args.schema) if args.schema else ImportSettings()
    columns, units = {}, {}
    for text in args.column:
        key, value = _pair(text, "--column")
        columns[key] = value
    for text in args.unit:
        key, value = _pair(text, "--unit")
        units[key] = value
    try:
        settings = base.merged(columns=columns, units=units, delimiter=args.delimiter, decimal=args.decimal,
                               header_row=args.header_row, p_atm=args.p_atm, resample=args.resample,
                               split_gaps=args.split_gaps, locked=args.locked,
                               pressure_cutoff=args.pressure_cutoff, encoding=args.encoding)
    except ConfigError as exc:  # name the export the flags were meant for
        msg = str(exc)
        raise ConfigError(f"pneumaopt import {args.raw}: {msg[len('import: '):] if msg.startswith('import: ') else msg}") \
            from None
    plant = None
    if args.plant is not None:
        from ..params import load_plant
        plant = load_plant(args.plant)
    result = import_log(args.raw, settings, plant=plant)
    paths = write_import(result, out_path(args.out), plant=plant)
    print(result.format())
    for piece, path in zip(result.pieces, paths):
        print(f"wrote {path} ({piece.log.n} samples, t = {piece.log.t[0]:.6g}-{piece.log.t[-1]:.6g} s, "
              f"source lines {piece.first_line}-{piece.last_line})")
    return 0
