name: dense_printed
