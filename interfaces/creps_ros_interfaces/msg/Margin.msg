# One peak of a cautious rollout as a fraction of its limit (1.0 = at the limit).
# name: "tilt" (body tilt) or "hit" (impact)
string name
float64 value
