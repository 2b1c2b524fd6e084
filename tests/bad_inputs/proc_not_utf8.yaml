procedure: ÿþ
