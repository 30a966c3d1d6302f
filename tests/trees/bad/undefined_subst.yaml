version: 1
params: {speed_mm_s: 0.1}
root:
  skill: Move
  params: {speed_mm_s: "${sped_mm_s}"}
