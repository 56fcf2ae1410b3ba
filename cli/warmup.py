"""``rfwm warmup``: compile and cache every numba kernel, so that commands start at once."""

from __future__ import annotations

import click

from rfwm.cli.common import atlas_bar, user_errors


@click.command("warmup")
@user_errors
def warmup_cmd():
    """Compile and cache every numba kernel (run once after installing or upgrading).

    Runs the representations and a few closed-loop steps of every controller on tiny
    inputs (a coarse atlas of the built-in yard is ray traced once, ~80 nodes), so the
    first real command starts without compiling. `make demo` and `make test` run it after
    the set-up; pip users run it once by hand.

    \b
    Example:
      rfwm warmup
    """
    from rfwm.infra.warmup import warmup

    with atlas_bar("ray tracing the warm-up atlas") as progress:
        r = warmup(progress=lambda text: click.echo(text, err=True), atlas_progress=progress)
    missing = f"; not reached: {', '.join(r['uncompiled'])}" if r["uncompiled"] else ""
    click.echo(
        f"compiled {r['compiled']} of {r['kernels']} kernels in {r['seconds']:.0f} s into {r['cache_dir']}{missing}"
    )
