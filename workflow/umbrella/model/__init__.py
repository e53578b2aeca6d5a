"""The physics: surfaces of revolution, meshes and cuts, pre-strain, energy terms, scene effects
(contact, pins).  Imports only umbrella.solve."""
