# a list at top level -> expect: top level: must be a mapping
- robots
- edges
