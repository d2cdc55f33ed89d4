"""Mission bags: rosbag2 (Jazzy) bag directories of MCAP files with ros2msg schemas and CDR messages.

``mcap_writer`` writes them crash-safely (the recorder node uses it), ``layout`` finds a bag's files
and refuses broken ones, ``reader`` reads them with rosbags, ``repair`` recovers a bag whose recorder
died, ``info`` describes a bag, ``resim`` re-simulates a recorded mission bit for bit, ``metrics``
recomputes its metrics, ``replayer`` republishes it on DDS, ``experience`` feeds it to the learner's
replay memory, ``simulated`` writes the bag of a mission flown in-process. See bags/README.md.
"""
