keyframes.stride=4
input: {format: rosbag, state: timestamp, color_topic: ""}
tokenize: {state: {mode: normal, mask: [true, false]}, tokenizer: {n_bins: 16, vocab_size: 100}}
