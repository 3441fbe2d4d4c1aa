# a Python object tag (code execution under yaml.load) -> expect: not valid YAML
robots: !!python/object/apply:os.system ['echo pwned']
