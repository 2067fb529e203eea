"""A helper module the captions stage imports inside a function."""


def top(rows, k):
    return sorted(r["value"] for r in rows)[-k:]
