# The paper's protocol (Kim et al., "Micromanipulation in Surgery"): goal → navigate → lower until
# contact → insert until puncture → hold for infusion → retract, with safety guards around every motion.
# The tree format is specified in docs/trees.md once the executive lands (issue 6); until then
# `rvc-bt run` refuses to run and says so.
tree:
  name: cannulation
  sequence:
    memory: true
    children:
      - skill: WaitForGoal
      - skill: Navigate
        params: {safe_height_mm: 0.6, tolerance_px: 0.5}
      - skill: LowerUntilContact
        params: {speed_mm_s: 0.15}
      - skill: InsertUntilPuncture
        params: {speed_mm_s: 0.1, max_depth_um: 200}
      - skill: Hold
        params: {duration_s: 2.0}
      - skill: Retract
        params: {speed_mm_s: 0.5, height_mm: 0.6}
