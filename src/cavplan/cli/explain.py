"""`cavplan explain`: campaign jobs replayed, and why their plans left the comfort bound on jerk.

Runs each episode given (``INDICES``, comma-separated, or ``--from DIR``: every episode whose
row in DIR/results.jsonl has a planned |jerk| with I ≥ 1 above the bound) with ``--planner``
again, here, on the installed code (:mod:`cavplan.studies.explain`), and prints per cycle above the
bound: the ego's state, p_rel and source, whether it was committed, the time since its view
first contradicted L_ext, the candidates, and the least risk a candidate within the bound would
have needed; above that, per episode, whether every such cycle came after the fault with the
CAV committed, and whether the bound was within reach at all. Writes OUT/explain.md,
OUT/explain.json and, per episode, the s–t diagram of its first such cycle (OUT/st-INDEX.png).
Rows of other code replay on the installed code: a note says so (the episode may then differ).
User errors raise :class:`UsageError` (exit code 2).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cavplan.cli.util import UsageError, progress_bar

MAX_EPISODES = 1000
MAX_INDEX = 1_000_000  # episode indices of a campaign (at most 1,000,000 episodes) are below it


def _indices(text: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"INDICES: not a comma-separated list of episode "
                                   f"indices: {text!r}") from None  # fmt: skip
    if not out or min(out) < 0 or max(out) >= MAX_INDEX:
        raise UsageError(f"INDICES: need episode indices from 0 to {MAX_INDEX - 1}, "
                                   f"got {text!r}")  # fmt: skip
    return list(dict.fromkeys(out))


def _from_results(src: Path, seed: int, planner: str,
                  code: str | None) -> tuple[list[int], str, int]:  # fmt: skip
    """Episodes of ``planner`` and ``seed`` above the comfort bound in SRC/results.jsonl, of
    one code fingerprint (``code``, else the installed code's, else the only one:
    :func:`cavplan.cli.campaign.choose_code`), that fingerprint, and the number of rows of
    ``planner`` and ``seed`` it has (none at all is an error: a wrong --planner or --seed
    would otherwise look like a clean campaign)."""
    from cavplan.cli.campaign import choose_code, load_rows
    from cavplan.studies import campaign as cm

    path = src / "results.jsonl"
    if not path.exists():  # (a FIFO, a directory: refused by load_rows, by name)
        raise UsageError(f"--from: no results in {src} ({path.name} is missing)")
    rows = load_rows(path, "--from", ("index", "planner"), UsageError)
    ours = [r for r in rows if r.get("sampler") == cm.SAMPLER]
    mine = [r for r in ours if r.get("seed") == seed and r.get("planner") == planner]
    if not mine:
        present = sorted({f"{r.get('planner')!r} (seed {r.get('seed')!r})" for r in ours})
        other = len(rows) - len(ours)
        raise UsageError(
            f"--from: no rows of {planner!r} and seed {seed} in {path} (present: "
            f"{', '.join(present) or 'none'}"
            + (f"; {other} rows of other sampler versions" if other else "")
            + ")"
        )
    code = choose_code(mine, code, "--from", path, UsageError)
    mine = cm.unique_rows(r for r in mine if str(r.get("code")) == code)
    over = [r for r in mine if cm.jerk_over([r])]
    return sorted({int(r["index"]) for r in over}), code, len(mine)


def explain(
    indices: Annotated[
        str | None, typer.Argument(help="episode indices of the campaign, comma-separated")
    ] = None,
    planner: Annotated[str, typer.Option(help="planner variant (as in cavplan campaign)")] = "full",
    seed: Annotated[int, typer.Option(help="campaign seed")] = 0,
    source: Annotated[
        Path | None,
        typer.Option("--from", help="take every episode above the bound from DIR/results.jsonl"),
    ] = None,
    code: Annotated[
        str | None,
        typer.Option(
            help="with --from: the code fingerprint of the rows (default: the "
            "installed code's, else the only one present)"
        ),
    ] = None,
    out: Annotated[Path, typer.Option(help="output directory")] = Path("runs/explain"),
    as_json: Annotated[bool, typer.Option("--json", help="print explain.json")] = False,
) -> None:
    """Replay campaign episodes and explain each planning cycle whose plan (I ≥ 1) left the
    comfort bound on jerk: state, reliability, commitment, and the least risk a plan within
    the bound would have needed."""
    from cavplan.config import LimitParams
    from cavplan.studies import campaign as cm
    from cavplan.studies.explain import (
        explain_job,
        job_verdict,
        markdown,
        plot_cycle,
        verdict_markdown,
    )

    if planner not in cm.PLANNERS:
        raise UsageError(f"--planner: unknown {planner!r} (known: "
                                   f"{', '.join(cm.PLANNERS)})")  # fmt: skip
    if (indices is None) == (source is None):
        raise UsageError("give either INDICES or --from DIR")
    if seed < 0:
        raise UsageError(f"--seed must be an integer >= 0, not {seed}")
    row_code = None
    if source is not None:
        idx, row_code, n = _from_results(source, seed, planner, code)
        if not idx:
            Console(soft_wrap=True).print(
                f"none of the {n} {planner} episodes of seed {seed} (code {row_code}) in "
                f"{source} is above the bound"
            )
            return
    elif code is not None:
        raise UsageError("--code goes with --from")
    else:
        idx = _indices(indices)
    if len(idx) > MAX_EPISODES:
        raise UsageError(f"{len(idx)} episodes: at most {MAX_EPISODES} at a time")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out: cannot write to {out} ({exc.strerror or exc})") from None
    console = Console(stderr=True)
    here = cm.code_fingerprint()
    if row_code is not None and row_code != here:
        console.print(f"note: rows of code {row_code}, replayed on {here}")
    jobs = []
    with progress_bar(console) as bar:
        task = bar.add_task("episodes", total=len(idx))
        for i in idx:
            job, kept, pl = explain_job(seed, i, planner)
            jobs.append(job)
            if kept:
                plot_cycle(kept[0], pl.junction, out / f"st-{i}.png")
            bar.advance(task)
    from cavplan.io.jsonable import jsonable

    bound = LimitParams().jerk_max
    verdicts = [job_verdict(j.to_dict(), bound) for j in jobs]
    data = jsonable({"seed": seed, "planner": planner, "code": here, "jerk_max": bound,
                     "jobs": [j.to_dict() for j in jobs], "verdicts": verdicts})  # fmt: skip
    (out / "explain.json").write_text(json.dumps(data, indent=1))
    md = verdict_markdown(verdicts, bound) + "\n## Cycles above the bound\n\n" + markdown(jobs)
    (out / "explain.md").write_text(f"# cavplan explain: {planner}, seed {seed}, code {here}\n\n"
                                    + md)  # fmt: skip
    if as_json:
        typer.echo(json.dumps(data))
        return
    typer.echo(md)
    typer.echo(f"written: {out / 'explain.md'}, {out / 'explain.json'}")
