# a bare string at top level -> expect: top level: must be a mapping
just a swarm
