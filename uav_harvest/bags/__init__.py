"""Mission bags: rosbag2 (Jazzy) bag directories of MCAP files with ros2msg schemas and CDR messages.

``mcap_writer`` writes them crash-safely (the recorder's ``writer_thread`` uses it), ``layout`` finds a bag's files
and refuses broken ones, ``reader`` reads them with rosbags, ``repair`` recovers a bag whose recorder
died, ``info`` describes a bag, ``resim`` re-simulates a recorded mission (exactly in its discrete state,
within a stated tolerance in its continuous values), ``metrics`` recomputes its metrics, ``experience``
feeds it to the learner's replay memory, ``simulated`` writes the bag of a mission flown in-process,
``metadata`` is the project's metadata record, ``schema`` matches recorded message types with the installed
ones by RIHS01 hash. Bags that ``ros2 bag`` or ``rosbags-convert`` wrote (MCAP or sqlite3) are read through
rosbags too. Republishing a bag on DDS is a node's work (:mod:`uav_harvest.nodes.bag_player`). No rclpy
here. See docs/bags.md.
"""
