# The policy the suite names (its class's `policy`; `suite.policy` in the composed config).
name: auto
