"""The EFEM solver: proposals, M-step, E-step, removals, joint phase and rejection (docs/method.md §3)."""
