"""The world description: object shapes, problems, the MuJoCo scene, the Panda's model, the camera and pictures."""
