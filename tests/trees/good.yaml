version: 1
name: demo
root:
  sequence: demo
  memory: true
  children:
    - skill: WaitForGoal
      name: goal
      params: {ticks: 1}
    - guard: navigate_safely
      while:
        - condition: RobotOK
        - condition: Flag
          name: frame_fresh
          params: {key: fresh}
      child:
        skill: Move
        name: navigate
        params: {speed_mm_s: 0.5, ticks: 2}
    - timeout: lower_timeout
      duration_s: 20
      child:
        retry: lower_retry
        num_failures: 2
        child:
          skill: Move
          name: lower
    - include: insert.yaml
      name: insert
      params: {speed_mm_s: 0.05}
    - parallel: watch
      policy: success_on_selected
      selected: [hold]
      children:
        - skill: Move
          name: hold
          params: {ticks: 2}
        - skill: Stay
          name: idle
