"""Safety filter between robots: a control barrier function for unicycles (issue 7)."""
