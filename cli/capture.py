"""``rfwm csi-info``: what a CSI file holds, as rfwm reads it."""

from __future__ import annotations

from pathlib import Path

import click

from rfwm.cli.common import dumps, spec_from_options, spec_option, user_errors
from rfwm.experiments.capture import CsiInfoSpec


@click.command("csi-info")
@click.argument("csi", type=click.Path(path_type=Path))
@spec_option(CsiInfoSpec, "format")
@spec_option(CsiInfoSpec, "key")
@spec_option(CsiInfoSpec, "resample")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@user_errors
def csi_info_cmd(csi, as_json, **options):
    """Shape, dtype, sampling rate and antenna/subcarrier layout of a CSI file.

    Reads capture tools' logs (Intel 5300 .dat, Atheros .dat, Nexmon .pcap, ESP32 .csv,
    PicoScenes .csi) and array files (.npy, .npz, MATLAB .mat v5/v7.3, HDF5) as the
    representation commands do, and reports whether the samples are uniform in time.

    \b
    Examples:
      rfwm csi-info walk.dat
      rfwm csi-info trace.mat --key csi_trace
      rfwm csi-info pi4.pcap --format nexmon --resample --json
    """
    from rfwm.experiments.capture import csi_info, describe_info

    info = csi_info(spec_from_options(CsiInfoSpec, options), csi)
    click.echo(dumps(info) if as_json else "\n".join(describe_info(info)))
