# switches the segmentation stage off (stages that need its output must be off too)
name: none
