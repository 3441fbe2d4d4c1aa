# a robot given as a bare name -> expect: robots[0]: must be a mapping
robots: [leader, f1]
