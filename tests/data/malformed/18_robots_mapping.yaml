# robots as a mapping instead of a list -> expect: robots: must be a non-empty list
robots: {leader: {role: leader}}
