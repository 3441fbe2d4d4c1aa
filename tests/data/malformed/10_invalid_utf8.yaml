# bytes that are not UTF-8 -> expect: cannot read
name: caféÿþ
robots: []
