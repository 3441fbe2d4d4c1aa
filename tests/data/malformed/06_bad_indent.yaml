# a mapping value where none is allowed (broken indentation) -> expect: not valid YAML
robots:
  - name: leader
   role: leader
