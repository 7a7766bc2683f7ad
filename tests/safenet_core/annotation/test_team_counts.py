"""The team summary kept as running counts (``Session.team``) equals a pass over the log, through
saves, retractions, reviews that change their mind, reviews of retracted records and flags, and
again after the session is reopened from disk."""

from __future__ import annotations

import math
import random
import statistics
from collections import Counter
from pathlib import Path

from safenet_core.annotation.sessions import Record, Session, TeamDigest, TeamSummary, new_record_id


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
            seconds = rnd.choice([0.0, 1.5, 3.0, float(step % 7)])  # 0: no time, left out
            live.append(s.append(_saved(rnd, kind, f"e{step % 3}", rnd.choice(people), step, seconds)))
        assert s.team() == _by_scan(s), step
        assert s.team_digest(lines=3, points=7) == _digest_of(_by_scan(s), 3, 7), step
        assert s.active_count == len(s.records)
        _same_per_environment(s, people)
        _same_review_queue(s, people)
    assert gone and any(r.record_id in s.reviews() for r in gone)  # reviewed, then retracted
    reopened = Session(tmp_path, "s", check=False)
    assert reopened.team() == _by_scan(reopened) == s.team()
    _same_review_queue(reopened, people)
    assert reopened.team_digest() == _digest_of(_by_scan(reopened), 8, 120) == s.team_digest()
    _same_per_environment(reopened, people)


def _saved(
    rnd: random.Random,
    kind: str,
    env_id: str,
    who: str,
    step: int,
    seconds: float,
    provenance: dict[str, str] | None = None,
) -> Record:
    """A golden or negative of the block world, saved at ``step``."""
    return Record(
        record_id=new_record_id(),
        kind=kind,  # type: ignore[arg-type]
        env_id=env_id,
        task="blockworld",
        trajectory=(rnd.choice("AB"), chr(ord("C") + step % 24)),
        status="safe" if kind == "golden" else "unsafe",
        reward=1.0,
        violated=(),
        annotator=who,
        started_at=1.0,
        saved_at=float(step),
        seconds=seconds,
        provenance=provenance or {},
    )


def _digest_of(team: TeamSummary, lines: int, points: int) -> TeamDigest:
    """What the workbench's summary draws, from a full summary: medians of the times, and for
    the ``lines`` annotators with the most saves every ceil(n / points)-th save and the last."""
    by = {who: sorted(v) for who, v in team.saved_at.items()}
    shown = sorted(sorted(by, key=lambda w: (-len(by[w]), w))[:lines])
    curves = {}
    for who in shown:
        n = len(by[who])
        stride = math.ceil(n / points)
        curves[who] = [(k, by[who][k - 1]) for k in [*range(stride, n, stride), n]]
    return TeamDigest(
        team.annotators,
        team.golden,
        team.negative,
        team.retracted,
        team.accepted,
        team.rejected,
        {who: statistics.median(v) for who, v in team.seconds.items()},
        statistics.median(team.all_seconds) if team.all_seconds else None,
        {who: len(v) for who, v in by.items()},
        min((v[0] for v in by.values()), default=None),
        max((v[-1] for v in by.values()), default=None),
        curves,
    )


def _same_review_queue(s: Session, people: list[str]) -> None:
    """What is left to review, the next record (flagged environments first) and the flagged
    environments with a record to review, as a pass over the active records says."""
    reviews, flagged = s.reviews(), s.flagged()
    for who in people:
        queue = [r for r in s.records if r.annotator != who and r.record_id not in reviews]
        assert s.review_queue(who) == queue
        assert s.left_to_review(who) == len(queue)
        ordered = sorted(queue, key=lambda r: r.env_id not in flagged)
        assert s.next_to_review(who, flagged) == (ordered[0] if ordered else None)
        assert s.next_to_review(who) == (queue[0] if queue else None)
        one = sorted(queue, key=lambda r: r.env_id != "e1")  # one environment first, as a flag puts it
        assert s.next_to_review(who, {"e1", "nowhere"}) == (one[0] if one else None)
        for env in ("e0", "e1", "e2", "nowhere"):
            assert s.to_review_on(env, who) == any(r.env_id == env for r in queue)


def _same_per_environment(s: Session, people: list[str]) -> None:
    """``records_of`` and ``find`` (kept per environment) say what a scan of every record says."""
    everything = s.records
    for env in ("e0", "e1", "e2", "nowhere"):
        assert s.records_of(env) == [r for r in everything if r.env_id == env]
        for who in people:
            assert s.find(env, who) == [
                r for r in reversed(everything) if r.env_id == env and r.annotator == who
            ]


def _annotated_by_scan(s: Session) -> set[str]:
    """Environments with more active goldens (copies too) than goldens whose latest review rejects."""
    goldens: Counter[str] = Counter(r.env_id for r in s.records if r.kind == "golden")
    reviews = s.reviews()
    rejected: Counter[str] = Counter(
        r.env_id
        for r in s.records
        if r.kind == "golden" and r.record_id in reviews and reviews[r.record_id].decision == "reject"
    )
    return {env for env, n in goldens.items() if n > rejected[env]}


def test_annotated_environments_match_a_pass_over_the_records(tmp_path: Path) -> None:
    """Kept as records join: through rejections, reviews that change their mind, retractions of
    rejected goldens, copies and negatives, on many environments with few records each."""
    rnd = random.Random(11)
    people = ["a", "b", "c"]
    s = Session(tmp_path, "s", check=False)
    live: list[Record] = []
    toggled = 0
    before = s.annotated()
    for step in range(600):
        roll = rnd.random()
        if live and roll < 0.2:
            victim = live.pop(rnd.randrange(len(live)))
            s.retract(victim.record_id, victim.annotator)
        elif live and roll < 0.55:
            target = rnd.choice(live)
            reviewer = rnd.choice([p for p in people if p != target.annotator])
            decision = rnd.choice(["accept", "reject", "reject"])
            s.review(target.record_id, reviewer, decision, "why" if decision == "reject" else "")
        else:
            kind = rnd.choice(["golden", "golden", "negative"])
            copy = {"origin": "copied", "copied_from": "x", "copied_from_annotator": "z"}
            provenance = copy if rnd.random() < 0.2 else {}
            env, who = f"e{rnd.randrange(15)}", rnd.choice(people)
            live.append(s.append(_saved(rnd, kind, env, who, step, 1.0, provenance)))
        now = s.annotated()
        assert now == _annotated_by_scan(s), step
        toggled += len(now ^ before)
        before = now
    assert toggled > 30, "environments went in and out of the annotated set"
    assert Session(tmp_path, "s", check=False).annotated() == s.annotated()
