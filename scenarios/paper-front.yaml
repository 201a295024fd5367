name: paper-front
description: "The paper scenario seen through the paper's front camera: the lower road area ahead of the windscreen."
extends: paper.yaml
camera:
  view: front
