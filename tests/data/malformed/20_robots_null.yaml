# robots: null -> expect: robots: must be a non-empty list
robots: ~
