# Sect. IV-D: the large looped building (64 x 44 m, two floors at 0 and 3.6 m). A ring corridor
# (centre line x 1.4..62.6, y 1.4..42.6) and two cross corridors (x = 32 and y = 22) make loops
# around four blocks of rooms. On floor 0: the whole ring, then the west half through the x = 32
# cross corridor; then up the stairwell (shaft x 2.8..5.8, y 2.8..5.3, entered from the ring
# through the 2.4 m doorway at x 3.2..5.6) and on floor 1 the south half through the y = 22
# corridor; back down and land at the start: about 520 m. The companion closes loops (visual
# place recognition verified by scan matching, iSAM2: issue 6), as the paper's vehicle did.
# Pass-through corners are accepted 0.25 m out: the turn cuts the corner by about that much.
name: two_floor_loops_large
description: several loops on both floors, over 400 m (paper Sect. IV-D)
building: two_floor_loops
start: {north_m: 8.0, east_m: 1.4, floor: 0, yaw_deg: 0}
flight: mission
companion: {slam: {loop_closure: {enabled: true}}}
mission:
  frame: local_ned
  speed_m_s: 1.0
  acceptance_m: 0.25
  end: land
  waypoints:
    - {north_m: 8.0, east_m: 1.4, height_m: 1.3}
    - {north_m: 62.6, east_m: 1.4, height_m: 1.3}
    - {north_m: 62.6, east_m: 42.6, height_m: 1.3}
    - {north_m: 1.4, east_m: 42.6, height_m: 1.3}
    - {north_m: 1.4, east_m: 1.4, height_m: 1.3}
    - {north_m: 32.0, east_m: 1.4, height_m: 1.3}
    - {north_m: 32.0, east_m: 42.6, height_m: 1.3}
    - {north_m: 1.4, east_m: 42.6, height_m: 1.3}
    - {north_m: 1.4, east_m: 1.4, height_m: 1.3}
    - {north_m: 4.4, east_m: 1.4, height_m: 1.3, hold_s: 1, acceptance_m: 0.2}
    - {north_m: 4.4, east_m: 4.05, height_m: 1.3, hold_s: 1, acceptance_m: 0.2}
    - {north_m: 4.4, east_m: 4.05, floor: 1, height_m: 1.3, hold_s: 1, acceptance_m: 0.2}
    - {north_m: 4.4, east_m: 1.4, floor: 1, height_m: 1.3}
    - {north_m: 62.6, east_m: 1.4, floor: 1, height_m: 1.3}
    - {north_m: 62.6, east_m: 22.0, floor: 1, height_m: 1.3}
    - {north_m: 1.4, east_m: 22.0, floor: 1, height_m: 1.3}
    - {north_m: 1.4, east_m: 1.4, floor: 1, height_m: 1.3}
    - {north_m: 4.4, east_m: 1.4, floor: 1, height_m: 1.3, hold_s: 1, acceptance_m: 0.2}
    - {north_m: 4.4, east_m: 4.05, floor: 1, height_m: 1.3, hold_s: 1, acceptance_m: 0.2}
    - {north_m: 4.4, east_m: 4.05, height_m: 1.3, hold_s: 1, acceptance_m: 0.2}
    - {north_m: 4.4, east_m: 1.4, height_m: 1.3, hold_s: 1, acceptance_m: 0.2}
    - {north_m: 8.0, east_m: 1.4, height_m: 1.3, hold_s: 2, acceptance_m: 0.1}
expect:
  max_position_error_m: 0.5
  max_estimate_error_m: 0.5
  return_to_start_within_m: 0.10
  all_items_reached: true
  no_collision: true
  floors_visited: [0, 1]
  min_path_length_m: 400
  max_duration_s: 1200
