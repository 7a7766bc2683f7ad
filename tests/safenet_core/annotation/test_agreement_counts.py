"""Agreement kept as running counts equals the pairs counted by brute force, through saves and
retractions of goldens and negatives by many annotators."""

from __future__ import annotations

import itertools
import random
from pathlib import Path

from safenet_core.annotation.sessions import Record, Session, new_record_id


def test_verdict_agreement_matches_brute_force_through_adds_and_retractions(tmp_path: Path) -> None:
    rnd = random.Random(1)
    s = Session(tmp_path, "s", check=False)
    live: list[Record] = []
    for step in range(400):
        if live and rnd.random() < 0.3:
            victim = live.pop(rnd.randrange(len(live)))
            s.retract(victim.record_id, victim.annotator)
        else:
            kind = rnd.choice(["golden", "negative"])
            r = Record(
                record_id=new_record_id(),
                kind=kind,  # type: ignore[arg-type]
                env_id=rnd.choice(["e1", "e2"]),
                task="blockworld",
                trajectory=(rnd.choice("AB"), chr(ord("C") + step % 24)),  # block labels, as saved
                status="safe" if kind == "golden" else "unsafe",
                reward=1.0,
                violated=(),
                annotator=rnd.choice(["a", "b", "c", "d"]),
                started_at=1.0,
                saved_at=2.0,
                seconds=1.0,
            )
            live.append(s.append(r))
        for env in ("e1", "e2"):
            mine = [r for r in live if r.env_id == env]
            who = {r.annotator for r in mine}
            safe = {r.annotator for r in mine if r.kind == "golden"}
            pairs = list(itertools.combinations(sorted(who), 2))
            agree = sum((x in safe) == (y in safe) for x, y in pairs)
            got = s.agreement(env)
            assert (got.verdict_pairs, got.verdict_agree) == (len(pairs), agree), step
