# YAML syntax: an unclosed flow sequence -> expect: not valid YAML
robots: [{name: leader, role: leader
