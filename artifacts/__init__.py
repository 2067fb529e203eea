"""The content-addressed artifact store: keys, atomic commit, partitions, locks, refs,
verify, gc and remotes. It knows nothing about radar (design.md §2)."""
