"""The team summary kept as running counts (``Session.team``) equals a pass over the log, through
saves, retractions, reviews that change their mind, reviews of retracted records and flags, and
again after the session is reopened from disk."""

from __future__ import annotations

import random
from collections import Counter
from pathlib import Path

from safenet_core.annotation.sessions import Record, Session, TeamSummary, new_record_id


def _by_scan(s: Session) -> TeamSummary:
    """What the summary shows, counted from the log, the active records and the latest reviews."""
    log, active, reviews = s.log, s.records, s.reviews()
    counts: dict[str, Counter[str]] = {
        k: Counter() for k in ("golden", "negative", "retracted", "accepted", "rejected")
    }
    for r in log:
        if r.kind == "retraction":
            counts["retracted"][r.annotator] += 1
    seconds: dict[str, list[float]] = {}
    for r in active:
        counts[r.kind][r.annotator] += 1
        review = reviews.get(r.record_id)
        if review is not None:
            counts["accepted" if review.decision == "accept" else "rejected"][r.annotator] += 1
        if r.seconds > 0:
            seconds.setdefault(r.annotator, []).append(r.seconds)
    saved_at: dict[str, list[float]] = {}
    for r in log:
        if r.kind in ("golden", "negative"):
            saved_at.setdefault(r.annotator, []).append(r.saved_at)
    return TeamSummary(
        frozenset(r.annotator for r in log if r.kind in ("golden", "negative", "retraction")),
        *(dict(counts[k]) for k in ("golden", "negative", "retracted", "accepted", "rejected")),
        {k: sorted(v) for k, v in seconds.items()},
        sorted(x for v in seconds.values() for x in v),
        saved_at,
    )


def test_team_counts_match_a_pass_over_the_log(tmp_path: Path) -> None:
    rnd = random.Random(5)
    people = ["a", "b", "c", "d", "e"]
    s = Session(tmp_path, "s", check=False)
    live: list[Record] = []
    gone: list[Record] = []
    for step in range(500):
        roll = rnd.random()
        if live and roll < 0.2:
            victim = live.pop(rnd.randrange(len(live)))
            s.retract(victim.record_id, victim.annotator)
            gone.append(victim)
        elif live and roll < 0.45:  # a review, or another review of a record already judged
            target = rnd.choice(live)
            reviewer = rnd.choice([p for p in people if p != target.annotator])
            decision = rnd.choice(["accept", "reject"])
            s.review(target.record_id, reviewer, decision, "why" if decision == "reject" else "")
        elif roll < 0.5:
            s.flag(f"e{step % 3}", "blockworld", rnd.choice(people), "note", {})
        else:
            kind = rnd.choice(["golden", "negative"])
            r = Record(
                record_id=new_record_id(),
                kind=kind,  # type: ignore[arg-type]
                env_id=f"e{step % 3}",
                task="blockworld",
                trajectory=(rnd.choice("AB"), chr(ord("C") + step % 24)),
                status="safe" if kind == "golden" else "unsafe",
                reward=1.0,
                violated=(),
                annotator=rnd.choice(people),
                started_at=1.0,
                saved_at=float(step),
                seconds=rnd.choice([0.0, 1.5, 3.0, float(step % 7)]),  # 0: no time, left out
            )
            live.append(s.append(r))
        assert s.team() == _by_scan(s), step
        _same_per_environment(s, people)
    assert gone and any(r.record_id in s.reviews() for r in gone)  # reviewed, then retracted
    reopened = Session(tmp_path, "s", check=False)
    assert reopened.team() == _by_scan(reopened) == s.team()
    _same_per_environment(reopened, people)


def _same_per_environment(s: Session, people: list[str]) -> None:
    """``records_of`` and ``find`` (kept per environment) say what a scan of every record says."""
    everything = s.records
    for env in ("e0", "e1", "e2", "nowhere"):
        assert s.records_of(env) == [r for r in everything if r.env_id == env]
        for who in people:
            assert s.find(env, who) == [
                r for r in reversed(everything) if r.env_id == env and r.annotator == who
            ]
