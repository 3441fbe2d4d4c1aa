# no robots at all -> expect: robots: must be a non-empty list
robots: []
