"""``bag_tool``: inspect, check, recover and mine rosbag2 MCAP bags (no ROS graph needed).

::

    bag_tool info BAG [--scan] [--json]
    bag_tool check BAG                      # read every record, verify chunk CRCs
    bag_tool reindex DIR                    # (alias: recover) after a crashed recorder
    bag_tool episodes BAG --out episodes.jsonl [--source real] [--iteration N] [--force]

Exit status 0 on success, 1 when the bag is unreadable (one line on stderr naming the file
and the byte offset), 2 on bad usage.
"""

from __future__ import annotations

import argparse
import json
import sys

from creps_ros.bag.errors import BagError

PROG = "bag_tool"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    info = sub.add_parser("info", help="summary: files, duration, messages per topic")
    info.add_argument("bag", help="bag directory or .mcap file")
    info.add_argument("--scan", action="store_true",
                      help="count from the files instead of metadata.yaml")
    info.add_argument("--json", action="store_true", help="machine-readable output")

    check = sub.add_parser("check", help="read every record and verify chunk CRCs")
    check.add_argument("bag")

    for name in ("reindex", "recover"):
        r = sub.add_parser(name, help="rebuild unfinished/damaged files and metadata.yaml"
                           if name == "reindex" else "same as reindex")
        r.add_argument("bag", help="bag directory")
        r.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                       help="chunk compression of rewritten files (default zstd)")

    ep = sub.add_parser("episodes", help="extract the learner's episode records (JSONL)")
    ep.add_argument("bag")
    ep.add_argument("--out", required=True, help="output file, e.g. state/episodes.jsonl")
    ep.add_argument("--topic", default="/learner/episodes", help="episode topic")
    ep.add_argument("--verdict-topic", default="/safety_gate/verdicts",
                    help="gate verdict topic (attached by candidate id)")
    ep.add_argument("--certificate-topic", default="/certified_policy",
                    help="certificate topic (attached to safe verdicts by candidate id)")
    ep.add_argument("--source", choices=("real", "sim"), help="keep only this source")
    ep.add_argument("--iteration", type=int, help="keep only this learner iteration")
    ep.add_argument("--force", action="store_true", help="replace an existing --out file")
    ep.add_argument("--key", help="the gate's key file: also count the episodes whose "
                    "policy carried a certificate that verifies (for the candidate and its "
                    "exact omega)")
    return p


def _signed_certificate(doc: object) -> tuple[object, float]:
    """A certificate as the bag gives it (the fields of a Certificate message, or the JSON
    wire form of earlier versions, as text or parsed) and its issue time; ValueError,
    KeyError or TypeError if it has none."""
    from creps_ros.safety.certificate import SignedCertificate

    if isinstance(doc, dict) and "payload" not in doc:          # the message's fields
        signed = SignedCertificate.from_dict(doc)
        issued = signed.issued_at
        if isinstance(issued, bool) or not isinstance(issued, (int, float)):
            raise TypeError("issued_at is not a number")
        return signed, float(issued)
    text = doc if isinstance(doc, str) else json.dumps(doc)
    return text, float.fromhex(json.loads(text)["payload"]["issued_at"])


def audit_certificates(episodes: list[dict], key: bytes) -> tuple[int, list[str]]:
    """How many episodes' attached gate verdicts carry a certificate that verifies with
    ``key`` and names the episode's candidate and exact omega, each certificate once; and
    what is wrong with the others. Time is judged at the certificate's issue (an audit
    comes later). The certificates logged for a candidate are tried in turn
    (``certificate``, then ``other_certificates``: anyone can publish one)."""
    from creps_ros.safety.certificate import CertificateError, CertificateVerifier

    ok, problems = 0, []
    verifier = CertificateVerifier(key)   # one memory of nonces: a reused one is refused
    for ep in sorted(episodes, key=lambda e: e.get("episode_id", 0)):
        what = f"episode {ep.get('episode_id')} ({ep.get('candidate_id')})"
        verdict = ep.get("verdict") or {}
        tried = [verdict.get("certificate"), *(verdict.get("other_certificates") or [])]
        tried = [c for c in tried if c is not None]
        if not tried:
            problems.append(f"{what}: no certificate in the bag")
            continue
        why = []
        for doc in tried:
            try:
                wire, issued = _signed_certificate(doc)
                cert = verifier.verify(wire, now=issued)
            except (CertificateError, KeyError, TypeError, ValueError) as exc:
                why.append(f"certificate does not verify: {exc}")
                continue
            if cert.candidate_id != ep["candidate_id"] or list(cert.omega) != list(ep["omega"]):
                why.append(f"the certificate is for {cert.candidate_id} / another omega")
                continue
            ok += 1
            break
        else:
            problems.append(f"{what}: " + "; ".join(why))
    return ok, problems


def run(args: argparse.Namespace) -> int:
    if args.command == "info":
        from creps_ros.bag.info import bag_info, format_info

        info = bag_info(args.bag, scan=args.scan)
        print(json.dumps(info.as_dict(), indent=1) if args.json else format_info(info))
        return 0
    if args.command == "check":
        from creps_ros.bag.reader import BagReader

        bag = BagReader(args.bag)
        counts: dict[str, int] = {}
        for m in bag.messages():
            counts[m.topic] = counts.get(m.topic, 0) + 1
        if bag.metadata is not None:
            for t in bag.metadata.topics:
                if counts.get(t.name, 0) != t.message_count:
                    print(f"{PROG}: warning: {t.name}: {counts.get(t.name, 0)} messages in the "
                          f"files, metadata.yaml says {t.message_count}", file=sys.stderr)
        print(f"ok: {sum(counts.values())} messages on {len(counts)} topics in "
              f"{len(bag.files)} file(s)")
        return 0
    if args.command in ("reindex", "recover"):
        from creps_ros.bag.recover import reindex

        meta, reports = reindex(args.bag, compression=args.compression)
        for r in reports:
            print(r.line())
        print(f"metadata.yaml rewritten: {meta.message_count} messages on "
              f"{len(meta.topics)} topics in {len(meta.files)} file(s)")
        return 0
    if args.command == "episodes":
        from creps_ros.learning.bag_episodes import extract_episodes, write_jsonl

        res = extract_episodes(args.bag, args.topic, args.verdict_topic, args.source,
                               args.iteration, args.certificate_topic)
        for s in res.skipped:
            print(f"{PROG}: skipped {s}", file=sys.stderr)
        out = write_jsonl(res.episodes, args.out, force=args.force)
        print(f"{out}: {res.summary()}")
        if args.key:
            from creps_ros.safety.certificate import load_key

            certified, problems = audit_certificates(res.episodes, load_key(args.key))
            for line in problems:
                print(f"{PROG}: {line}", file=sys.stderr)
            print(f"certificates: {certified} of {len(res.episodes)} episodes carried a "
                  f"certificate that verifies")
            return 0 if certified == len(res.episodes) else 1
        return 0
    raise AssertionError(args.command)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return run(args)
    except BagError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
