"""Physics parts: atmosphere, parachute inflation, lines, chute geometry, aerodynamics."""
