# a list that contains itself -> expect: robots[0]: must be a mapping
robots: &r [*r]
