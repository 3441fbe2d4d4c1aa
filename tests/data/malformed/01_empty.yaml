# an empty file -> expect: robots: missing required field
