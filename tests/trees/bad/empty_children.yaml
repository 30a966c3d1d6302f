version: 1
root:
  selector: fallback
  memory: false
  children: []
